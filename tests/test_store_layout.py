"""A sweep file's layout is its own: it records the maps it was laid out with (attributes
``maps``, JSON, and ``layout_version``), and every reader, checker and writer takes that list;
a file without it (every file written before, such as the committed results/) holds the
frozen legacy maps. So a metric added later, built in or from outside, leaves every older file
reading and resuming, and a metric registered from outside is written to new files.

The example metric is examples/jaxsim_examples/metrics.py (on PYTHONPATH for these tests)."""

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

import jaxsim
from jaxsim import cli
from jaxsim.analysis import plots, summary, tables
from jaxsim.engine import store, sweep_file
from jaxsim.model import maps as M, registry
from jaxsim.model.maps import LEGACY_MAPS, quantile

ROOT = Path(__file__).resolve().parents[1]
TINY = {"name": "layout", "trials_per_cell": 2, "params": {"duration": 0.2},
        "grid": {"tau": [0.05, 0.1, 0.15]}}


pytestmark = pytest.mark.usefixtures("registries_restored")


def undo(out, cells):
    """The file as a sweep stopped before ``cells`` (flat) were run leaves it."""
    with h5py.File(out, "r+") as f:
        for c in cells:
            f["done"][c] = False
            for k in ("t_conv", "rms_error"):
                f[k][c] = np.nan
        f.attrs["complete"] = False


def register_peak_w_median():
    """A metric added here (registered from this test module, undone by the fixture)."""
    @jaxsim.register("metric", "peak_w_median", units="rad/s", source="peak_w")
    def peak_w_median(outcome):
        """median peak |w|"""
        return quantile(outcome["peak_w"], 0.5)


def test_the_legacy_maps_are_the_built_in_maps_of_today():
    assert LEGACY_MAPS == ("stable_fraction", "diverged_fraction", "t_conv_median",
                           "t_conv_p90", "t_tau_median")
    assert M.MAP_FIELDS == LEGACY_MAPS == M.map_fields()  # until a metric is added
    with h5py.File(ROOT / "results" / "default.h5", "r") as f:
        assert "maps" not in f.attrs and "layout_version" not in f.attrs
        assert sweep_file.map_names(f.attrs) == LEGACY_MAPS


def test_a_metric_added_later_leaves_the_committed_file_reading(tmp_path, capsys):
    path = tmp_path / "default.h5"
    shutil.copy(ROOT / "results" / "default.h5", path)
    before = summary.sweep_summary(path)
    p90 = tables.value_text(path, "t_conv_p90", "range", {}, [])
    register_peak_w_median()
    assert "peak_w_median" in M.map_fields()
    assert summary.sweep_summary(path) == before
    assert cli.main(["info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "maps: stable_fraction, diverged_fraction, t_conv_median, t_conv_p90, " \
           "t_tau_median (layout 0" in text
    assert cli.main(["info", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["maps"] == list(LEGACY_MAPS) and doc["layout_version"] == 0
    assert cli.main(["plot", str(path), "--metric", "t_conv_median", "-o",
                     str(tmp_path / "t.png")]) == 0
    assert (tmp_path / "t.png").stat().st_size > 0
    assert tables.value_text(path, "t_conv_p90", "range", {}, []) == p90
    with pytest.raises(jaxsim.JaxsimError, match=r"no metric 'peak_w_median'; available: "
                                                 r"stable_fraction, diverged_fraction"):
        plots.load(path, "peak_w_median")  # the file's maps, not the metric table's


@pytest.mark.slow
def test_a_file_written_before_the_registration_resumes_with_its_own_maps(tmp_path):
    whole = jaxsim.sweep(TINY, workers=0)
    for legacy in (False, True):
        out = tmp_path / f"before_{legacy}.h5"
        jaxsim.sweep(TINY, out=out, workers=0)
        undo(out, [1, 2])  # one cell of three run
        if legacy:  # as a file written before the layout was recorded
            with h5py.File(out, "r+") as f:
                del f.attrs["maps"], f.attrs["layout_version"]
        with h5py.File(out, "r") as f:
            assert f["done"][()].tolist() == [True, False, False]
        register_peak_w_median()
        ds = jaxsim.sweep(TINY, out=out, workers=0, resume=True)
        assert "peak_w_median" not in ds
        for name in whole.data_vars:
            np.testing.assert_array_equal(ds[name].values, whole[name].values, err_msg=name)
        with store.open_jaxsim(out, "sweep") as f:
            assert bool(f.attrs["complete"]) and sweep_file.map_names(f.attrs) == LEGACY_MAPS
            assert ("maps" in f.attrs) is not legacy
        registry._TABLES["metric"]._entries.pop("peak_w_median")


def test_a_file_written_with_the_new_metric_carries_its_dataset_and_resumes(tmp_path):
    register_peak_w_median()
    whole = jaxsim.sweep(TINY, workers=0)
    assert whole["peak_w_median"].dims == ("tau",)
    np.testing.assert_array_equal(whole["peak_w_median"].values,
                                  quantile(whole["peak_w"].values, 0.5))
    assert whole["peak_w_median"].attrs["units"] == "rad/s"
    out = tmp_path / "new.h5"
    jaxsim.sweep(TINY, out=out, workers=0)
    undo(out, [0, 2])
    ds = jaxsim.sweep(TINY, out=out, workers=0, resume=True)
    for name in whole.data_vars:
        np.testing.assert_array_equal(ds[name].values, whole[name].values, err_msg=name)
    with h5py.File(out, "r") as f:
        assert json.loads(f.attrs["maps"]) == [*LEGACY_MAPS, "peak_w_median"]
        assert f.attrs["layout_version"] == M.LAYOUT_VERSION
    # without the metric registered, the file still reads, and refuses to resume in one line
    registry._TABLES["metric"]._entries.pop("peak_w_median")
    assert "peak_w_median" in summary.info_data(out)["maps"]
    assert plots.load(out, "peak_w_median").value.shape == (3,)
    with h5py.File(out, "r+") as f:
        f["done"][2] = False
        f.attrs["complete"] = False
    with pytest.raises(jaxsim.JaxsimError, match=r"new.h5: maps='peak_w_median' \(a map of "
                                                 r"the file\) is not a registered metric; "
                                                 r"registered: stable_fraction"):
        jaxsim.sweep(TINY, out=out, workers=0, resume=True)


def test_a_metric_from_a_study_s_components_is_written_to_its_file(tmp_path, examples_on_path,
                                                                   capsys):
    study = {**TINY, "components": ["jaxsim_examples.metrics"]}
    out = tmp_path / "m.h5"
    ds = jaxsim.sweep(study, out=out, workers=0)
    np.testing.assert_array_equal(ds["rms_error_median"].values,
                                  quantile(ds["rms_error"].values, 0.5))
    assert ds["rms_error_median"].attrs["units"] == "m"
    assert np.isfinite(ds["rms_error_median"].values).all()
    assert cli.main(["info", str(out)]) == 0
    assert "t_tau_median, rms_error_median (layout 1)" in capsys.readouterr().out
    d = plots.load(out, "rms_error_median")
    assert plots.label("rms_error_median") == "median RMS position error [m]"
    assert d.lo is not None  # its source's 10-90 % band, as for the built-in medians
    assert cli.main(["plot", str(out), "--metric", "rms_error_median", "-o",
                     str(tmp_path / "m.png")]) == 0


@pytest.mark.parametrize("attrs, problem", [
    ({"maps": "[1, 2]"}, "attribute 'maps' is '[1, 2]', expected a JSON list of names"),
    ({"maps": "not json"}, "attribute 'maps' is 'not json', expected a JSON list of names"),
    ({"layout_version": 9}, "attribute 'layout_version' is 9; this jaxsim reads layouts 1 "
                            "to 1"),
    ({"layout_version": "1"}, "attribute 'layout_version' is str"),
    ({"maps": json.dumps([*LEGACY_MAPS, "absent"])}, "no dataset 'absent'"),
])
def test_a_damaged_layout_is_one_line(tmp_path, attrs, problem):
    out = tmp_path / "d.h5"
    jaxsim.sweep({**TINY, "grid": {}}, out=out, workers=0)
    with h5py.File(out, "r+") as f:
        for k, v in attrs.items():
            f.attrs[k] = v
    with pytest.raises(jaxsim.JaxsimError) as e:
        store.open_jaxsim(out, "sweep")
    assert str(e.value).startswith(f"{out}: damaged jaxsim sweep file: {problem}")
    assert "\n" not in str(e.value)


def test_a_metric_may_not_take_a_dataset_s_name_or_read_what_is_not_an_outcome():
    for name in ("stable", "done", "stable_fraction_lo", "tau"):
        with pytest.raises(jaxsim.JaxsimError, match=rf"^register: metric='{name}' is not "
                                                     r"allowed; a metric's name is a dataset"):
            jaxsim.register("metric", name)(lambda o: o)
        assert name not in jaxsim.components("metric")
    with pytest.raises(jaxsim.JaxsimError, match=r"^register: metric 'm': source/inputs "
                                                 r"'speed' is not an outcome; allowed: stable"):
        jaxsim.register("metric", "m", source="speed")(lambda o: o)
