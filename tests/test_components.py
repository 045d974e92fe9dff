"""Registries and components from outside the package (jaxsim.register, jaxsim.components, a
study's `components`): the tables the parameters come from, a controller of one's own swept on
worker processes, what a study that names modules may import, and what every file records.

The example package is examples/jaxsim_examples (on PYTHONPATH for these tests and their
worker processes)."""

import json
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

import jaxsim
from jaxsim import cli
from jaxsim.engine import study as S
from jaxsim.model import params as P, registry



pytestmark = pytest.mark.usefixtures("registries_restored")


def test_every_kind_has_its_table_and_the_parameters_come_from_it():
    assert P.parameters_page() == (Path(__file__).resolve().parents[1] / "docs" /
                                   "parameters.md").read_text(encoding="utf-8")
    assert set(registry.KINDS) >= {"controller", "estimator", "trajectory", "noise",
                                   "integrator", "metric"}
    forms = jaxsim.components("estimator")
    assert tuple(forms) == ("oracle", "differentiator", "increments", "washout")
    assert P.SPECS["w_source"].choices == forms.names()
    assert P.SPECS["controller"].choices[0] == "flatness"
    assert P.SPECS["trajectory"].choices == jaxsim.components("trajectory").names()
    assert P.SPECS["integrator"].choices == ("euler", "heun")
    assert P.SPECS["noise_model"].choices[0] == "clipped_normal"
    assert P.FORM_GAIN == {"oracle": 0.02, "differentiator": 0.02, "increments": 0.1,
                           "washout": 0.1}
    assert callable(jaxsim.components("controller")["flatness"])
    assert "t_conv_median" in jaxsim.components("metric")


def test_a_table_is_read_only_and_unknown_names_get_one_line():
    table = jaxsim.components("controller")
    with pytest.raises(TypeError):
        table["mine"] = print  # a Mapping, not a dict
    with pytest.raises(jaxsim.JaxsimError, match=r"^controller='nope' is not a registered "
                                                 r"controller; registered: flatness"):
        table["nope"]
    with pytest.raises(jaxsim.JaxsimError, match=r"^components: kind='plant' is unknown; "
                                                 r"allowed: controller, estimator"):
        jaxsim.components("plant")
    with pytest.raises(jaxsim.JaxsimError, match=r"controller='nope' is not allowed; "
                                                 r"controller must be one of 'flatness'"):
        P.resolve({"controller": "nope"})


def test_registering_a_taken_name_or_parameter_is_refused():
    with pytest.raises(jaxsim.JaxsimError, match=r"^register: controller='flatness' is "
                                                 r"already registered"):
        jaxsim.register("controller", "flatness")(lambda *a: a)
    with pytest.raises(jaxsim.JaxsimError, match=r"^register: controller:clash parameter "
                                                 r"'k1' is already a parameter"):
        jaxsim.register("controller", "clash", params={"k1": jaxsim.Spec(1.0, "-", "")})(
            lambda *a: a)
    assert "clash" not in jaxsim.components("controller")  # undone


# about 40 s on 2 shared cores: two worker processes import JAX and compile (the issue's
# done-when: CI runs it)
@pytest.mark.slow
def test_a_copy_of_flatness_from_outside_sweeps_on_workers_to_the_same_maps(
        tmp_path, examples_on_path):
    """The issue's done-when: a module outside the package takes the registered flatness
    controller, registers flatness_copy calling it; a study naming the module sweeps on
    worker processes to maps identical, bit for bit, to the built-in's."""
    from jaxsim.engine import blocks

    traces = blocks.TRACES["count"]
    maps = {}
    for controller in ("flatness", "flatness_copy"):
        study = tmp_path / f"{controller}.toml"
        study.write_text('name = "copy"\ntrials_per_cell = 4\n'
                         'components = ["jaxsim_examples.flatness_copy"]\n'
                         f'[params]\nduration = 0.4\nnoise_std = 0.05\ncontroller = '
                         f'"{controller}"\n[grid]\ntau = [0.05, 0.12]\n')
        out = tmp_path / f"{controller}.h5"
        maps[controller] = jaxsim.sweep(study, out=out, workers=2)
    ds = maps["flatness_copy"]
    for name in ds.data_vars:
        np.testing.assert_array_equal(maps["flatness"][name].values, ds[name].values,
                                      err_msg=name)  # bit for bit
    assert np.isfinite(ds["rms_error"].values).all()  # the trials ran (not all NaN)
    with h5py.File(out) as f:
        made = json.loads(f.attrs["components"])
    assert {"kind": "controller", "name": "flatness_copy",
            "module": "jaxsim_examples.flatness_copy", "version": "0.1"} in made
    assert not {c["name"] for c in made} & {"flatness"}  # what the file's trials ran
    assert blocks.TRACES["count"] == traces  # the worker processes traced, not this one


@pytest.mark.slow  # about 20 s: four compiled configurations
def test_copies_of_every_other_kind_from_outside_sweep_to_the_built_ins_maps(
        examples_on_path):
    """An estimator form, a trajectory, a noise model and an integrator registered from
    outside the package (jaxsim_examples.copies), each the built-in called through its
    table, sweep to the built-ins' maps bit for bit; with the copied Heun scheme the
    differentiator form takes Heun's branch (the integrator's registered `stages`, not its
    name)."""
    def study(form, trajectory, noise, integrator):
        return {"name": "copies", "trials_per_cell": 4,
                "components": ["jaxsim_examples.copies"],
                "params": {"duration": 0.4, "noise_std": 0.05, "trajectory": trajectory,
                           "noise_model": noise, "integrator": integrator},
                "grid": {"w_source": [form, "differentiator"], "tau": [0.05, 0.12]}}

    built_in = jaxsim.sweep(study("increments", "bezier", "clipped_normal", "heun"),
                            workers=0)
    copies = jaxsim.sweep(study("increments_copy", "bezier_copy", "clipped_normal_copy",
                                "heun_copy"), workers=0)
    for name in built_in.data_vars:
        np.testing.assert_array_equal(built_in[name].values, copies[name].values,
                                      err_msg=name)  # bit for bit
    assert np.isfinite(copies["rms_error"].values).all()  # the trials ran


SATURATED = {"name": "sat", "trials_per_cell": 2, "components": ["jaxsim_examples.saturated"],
             "params": {"duration": 0.2, "controller": "saturated_flatness"},
             "grid": {"accel_max": [0.5, 1000.0]}}


def test_the_example_controller_declares_a_parameter_that_is_listed_checked_and_traced(
        examples_on_path, capsys):
    from jaxsim.engine.plan import block_params, plan

    assert cli.main(["params", "--components", "jaxsim_examples.saturated"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines()
                if x.startswith("accel_max "))
    assert "m/s²" in line and "saturated_flatness" in line and "5" in line
    with pytest.raises(jaxsim.JaxsimError, match=r"^overrides: accel_max=-1 is out of range; "
                                                 r"accel_max must be a number in \(0, 1e\+06\]"):
        jaxsim.sweep({**SATURATED, "grid": {}}, overrides={"accel_max": -1})
    pl = plan(S.from_dict(SATURATED))
    p = block_params(pl, np.array([0, 0, 1, 1]))
    np.testing.assert_array_equal(p.extra["accel_max"], np.float32([0.5, 0.5, 1000, 1000]))
    assert pl.statics[()].controller == "saturated_flatness"
    assert pl.statics[()].components == ("jaxsim_examples.saturated",)


def test_a_components_parameter_is_a_leaf_like_the_others(examples_on_path):
    import jaxsim_examples.saturated  # noqa: F401 (registers accel_max)

    p = P.params_of(P.resolve({"controller": "saturated_flatness"}), float)
    assert P.value_of(p, "accel_max") == 5.0 and P.value_of(p, "k1") == 150.0
    q = P.with_values(p, {"accel_max": 2.0, "k1": 1.0})
    assert (q.extra["accel_max"], q.k1) == (2.0, 1.0)
    assert (p.extra["accel_max"], p.k1) == (5.0, 150.0)  # p itself unchanged
    leaves = P.leaves(q)
    assert len(leaves) == len(P.TRACED_KEYS) + len(q.extra)
    assert P.from_leaves(leaves, tuple(q.extra)) == q


@pytest.mark.bench  # about 45 s on 2 shared cores: three sweeps, two compiled controllers
def test_the_example_controller_sweeps_over_its_own_parameter(examples_on_path):
    peak = jaxsim.sweep(SATURATED, workers=0)["peak_w"].values  # [accel_max, trial]
    assert np.isfinite(peak).all()
    assert not np.array_equal(peak[0], peak[1])  # a tight limit changes what the loop does
    # with the limit far above every acceleration (1e6 against < 1e3 m/s²) tanh is the
    # identity to ~1e-7: the built-in controller's numbers, to float32 rounding
    one = {**SATURATED, "grid": {}}
    loose = jaxsim.sweep({**one, "params": {**one["params"], "accel_max": 1e6}}, workers=0)
    plain = jaxsim.sweep({**one, "params": {"duration": 0.2}}, workers=0)
    np.testing.assert_allclose(loose["peak_w"].values, plain["peak_w"].values, rtol=1e-4)


@pytest.mark.parametrize("name", ["../evil", "/tmp/evil.py", "evil.py", "sub/mod",
                                  "a..b", "", 3])
def test_a_study_names_modules_only_never_paths(tmp_path, name):
    with pytest.raises(jaxsim.JaxsimError) as e:
        S.from_dict({"components": [name], "params": {}}, source="s.toml")
    msg = str(e.value)
    assert msg.startswith(f"s.toml: components: components entry {name!r} is not allowed; "
                          f"give the dotted name of an installed module")
    assert "\n" not in msg


def test_a_module_that_is_not_installed_is_one_line_and_nothing_is_run(tmp_path,
                                                                       monkeypatch):
    # a file beside the study (and in the working directory) is not imported by its name
    (tmp_path / "beside.py").write_text("raise SystemExit('ran code from beside the study')\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", ".")])
    with pytest.raises(jaxsim.JaxsimError, match=r"^s.toml: components: components entry "
                                                 r"'beside' cannot be imported"):
        S.from_dict({"components": ["beside"], "params": {}}, source="s.toml")
    with pytest.raises(jaxsim.JaxsimError, match=r"^s.toml: components=.* must be a list"):
        S.from_dict({"components": "jaxsim_examples", "params": {}}, source="s.toml")


def test_simulate_imports_components_before_its_parameters(tmp_path, capsys,
                                                           examples_on_path):
    """`simulate --components MODULE`: the module's controller and its own parameter are
    known to --set, and the run file records the component; without it the refusal names
    the way to register more."""
    from jaxsim import cli

    out = tmp_path / "sat.h5"
    assert cli.main(["simulate", "--components", "jaxsim_examples.saturated", "--set",
                     "controller=saturated_flatness", "--set", "accel_max=2", "--set",
                     "duration=0.05", "-o", str(out)]) == 0
    with h5py.File(out) as f:
        made = json.loads(f.attrs["components"])
        assert float(f.attrs["accel_max"]) == 2.0
    assert {"kind": "controller", "name": "saturated_flatness",
            "module": "jaxsim_examples.saturated", "version": "0.1"} in made
    capsys.readouterr()


def test_a_component_name_not_registered_says_how_to_register_more(capsys):
    from jaxsim import cli

    assert cli.main(["simulate", "--set", "controller=nobody", "-o", "/nonexistent/x.h5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "controller='nobody' is not allowed" in err
    assert "--components" in err and "`components`" in err


@pytest.mark.slow
def test_every_result_file_records_its_components_and_info_shows_them(tmp_path, capsys):
    from jaxsim.engine import layout, store

    out = tmp_path / "run.h5"  # a run file as `jaxsim simulate` writes it (without the run)
    store.write_run(out, {k: np.arange(3.0) for k in layout.SERIES_META}, P.resolve({}),
                    {"stable": True}, 1)
    sweep = tmp_path / "s.h5"
    jaxsim.sweep({"name": "s", "params": {"duration": 0.2}}, out=sweep, workers=0)
    capsys.readouterr()
    builtins = {("controller", "flatness"), ("trajectory", "bezier"), ("estimator", "oracle"),
                ("noise", "clipped_normal"), ("integrator", "euler")}
    for path in (out, sweep):
        with h5py.File(path) as f:
            made = json.loads(f.attrs["components"])
        assert {(c["kind"], c["name"]) for c in made} == builtins
        assert {(c["module"], c["version"]) for c in made} == {("jaxsim", jaxsim.__version__)}
        assert cli.main(["info", str(path)]) == 0
        text = capsys.readouterr().out
        assert (f"made by the components: controller flatness (jaxsim {jaxsim.__version__}), "
                f"estimator oracle" in text)
        assert cli.main(["info", str(path), "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert {"kind": "noise", "name": "clipped_normal", "module": "jaxsim",
                "version": jaxsim.__version__} in doc["components"]
    # a swept choice records every value of its axis
    axes = {"w_source": np.array(["oracle", "washout"], dtype=object)}
    names = [c["name"] for c in registry.used(P.resolve({}), axes) if c["kind"] == "estimator"]
    assert names == ["oracle", "washout"]


def test_a_module_version_falls_back_to_its_distribution_then_unknown():
    assert registry.module_version("numpy") == np.__version__
    assert registry.module_version("h5py.h5f") == h5py.__version__
    assert registry.module_version("tests_no_such_module_anywhere") == "unknown"


def test_the_default_fingerprint_is_the_one_it_was_before_the_registries():
    """controller, noise_model (and integrator) at their defaults do not enter it: the
    committed results keep resuming (tests/test_results.py checks those files too)."""
    from jaxsim.engine.plan import plan

    s = S.from_dict({"name": "f", "params": {"duration": 1.0}})
    with_default = S.from_dict({"name": "f", "params": {"duration": 1.0,
                                                        "controller": "flatness",
                                                        "noise_model": "clipped_normal"}})
    assert plan(s).fingerprint() == plan(with_default).fingerprint()
    heun = S.from_dict({"name": "f", "params": {"duration": 1.0, "integrator": "heun"}})
    assert plan(s).fingerprint() != plan(heun).fingerprint()


def test_the_docs_say_where_the_key_is_documented_that_a_study_naming_modules_runs_code():
    root = Path(__file__).resolve().parents[1]
    api = (root / "docs" / "api.md").read_text(encoding="utf-8")
    assert "**A study file that names modules runs code.**" in api
    assert "imports only\n*installed* modules, by their dotted names" in api
    files = (root / "docs" / "files.md").read_text(encoding="utf-8")
    assert "a study that names modules runs their code" in " ".join(files.split())
