"""Bad input and injected faults: fuzzed inputs, injected faults end to end, numerical faults kept inside
their trial, and bounded work.

The contract under test (docs/failures.md): bad input — a study document, a ``--set``
value, a result file, an output path — is either accepted or refused with a
:class:`~jaxsim.errors.JaxsimError`, which the CLI turns into exit status 2 and one line on
stderr; no other exception reaches the user, nothing is written, and no work proportional to a
huge grid is done before the refusal.

Tests that were ``xfail(strict=True)`` asserted the correct behaviour where jaxsim did not yet
show it; each reason says exactly what happens today. Fixing the bug turns the test into an
XPASS, which fails the run until the mark is removed.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from jaxsim import cli
from jaxsim.model import params
from jaxsim.engine import plan, study
from jaxsim.errors import JaxsimError
from jaxsim.model.metrics import OUTCOME_FIELDS

# JAXSIM_FUZZ_EXAMPLES=5000 fuzzes deeper (the default keeps this file at a few seconds)
FUZZ = settings(max_examples=int(os.environ.get("JAXSIM_FUZZ_EXAMPLES", "200")), deadline=None,
                database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.filter_too_much])

# Integers beyond float range (|n| ≥ 2**1024) once escaped as OverflowError
# (test_integers_beyond_float_range_are_refused); the fuzz now draws them too.
FLOAT_SAFE_INT = 2**1100

# Axes that check_relations once broadcast against each other (allocating the whole grid:
# test_huge_coupled_grid_is_refused_without_allocating_it); it now uses each axis's extremes,
# so these get long ranges like every other axis.
COUPLED = ()


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{err}"
    assert "Traceback" not in err
    return lines[0]


def jaxsim(capsys, *argv) -> tuple[int, str, str]:
    """``jaxsim ARGV`` in-process: (exit status, stdout, stderr). An exception escaping
    cli.main is what a user would see as a traceback: it fails the test."""
    capsys.readouterr()
    try:
        rc = cli.main([str(a) for a in argv])
    except Exception as e:
        pytest.fail(f"jaxsim {' '.join(map(str, argv))}: {type(e).__name__} escaped "
                    f"(a traceback for the user): {e}")
    out, err = capsys.readouterr()
    return rc, out, err


# =============================================================================================
# 1. Fuzzed inputs
# =============================================================================================

INTERESTING_FLOATS = [0.0, -0.0, 5e-324, 1e-300, 1e-9, 1e-5, 1e-3, 0.01, 0.04, 0.1, 0.15, 0.3,
                      0.5, 1.0, 2.0, 10.0, 10.5, 3600.0, 3601.0, 1e4, 1e6, 1e30, 1e308, -1.0,
                      -1e308, math.inf, -math.inf, math.nan]
INTERESTING_INTS = [0, 1, -1, 2, 3, 16, 100_000, 100_001, 10**7, 10**7 + 1, 2**32 - 1, 2**32,
                    2**63, -(2**63), 2**64, FLOAT_SAFE_INT]
CHOICE_WORDS = ["bezier", "eight", "circle", "square", "oracle", "differentiator", "float32",
                "float64", "float16", "", " ", "1.0", "inf", "nan", "/", "a/b", "\0"]

numbers = st.one_of(st.sampled_from(INTERESTING_FLOATS), st.sampled_from(INTERESTING_INTS),
                    st.floats(), st.integers(-FLOAT_SAFE_INT, FLOAT_SAFE_INT))
scalars = st.one_of(numbers, st.booleans(), st.none(), st.sampled_from(CHOICE_WORDS),
                    st.text(max_size=6), st.datetimes(), st.dates(), st.times())
param_keys = st.one_of(st.sampled_from(params.known_keys()),
                       st.sampled_from(["seed", "Tau", "tau ", "l", "", "hold_until", "dtype"]),
                       st.text(max_size=6))
junk = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                    | st.dictionaries(st.text(max_size=5), inner, max_size=4), max_leaves=8)


def nums(key: str):
    small = [-1, 0, 1, 2, 3, 7, 50, 2.5, "3", True, None, 100_001, 10**9]
    big = [1000, 100_000]  # very long axes, cheap only where no relation broadcasts them
    return st.sampled_from(small if key in COUPLED else small + big)


def axis_spec(key: str):
    long_lists = st.sampled_from([10, 1000] if key in COUPLED else [10, 1000, 5000]).map(
        lambda n: [0.001 * (i + 1) for i in range(n)])
    too_long = st.just([0.1] * (study.MAX_AXIS + 1))  # refused on its length, before checks
    rng = st.fixed_dictionaries(
        {"start": numbers, "stop": numbers, "num": nums(key)},
        optional={"log": st.one_of(st.booleans(), scalars), "step": scalars})
    partial = st.dictionaries(st.sampled_from(study.RANGE_KEYS + ("stop ", "Num")), numbers,
                              max_size=3)
    return st.one_of(st.lists(st.one_of(numbers, scalars), max_size=6),
                     st.lists(st.sampled_from(CHOICE_WORDS), max_size=4),
                     long_lists, too_long, rng, partial, junk)


def grids():
    entry = param_keys.flatmap(lambda k: st.tuples(st.just(k), axis_spec(k)))
    return st.lists(entry, max_size=4, unique_by=lambda kv: kv[0]).map(dict)


def plausible(key: str):
    """A value of roughly the right kind for ``key`` (often valid, sometimes not)."""
    spec = params.SPECS.get(params.ALIASES.get(key, (key,))[0])
    if spec is not None and spec.is_choice:
        return st.one_of(st.sampled_from(spec.choices), st.sampled_from(CHOICE_WORDS), scalars)
    return st.one_of(st.sampled_from([0.0, 0.02, 0.1, 0.5, 1, 2, 5.0]), numbers, scalars)


param_tables = st.lists(param_keys.flatmap(lambda k: st.tuples(st.just(k), plausible(k))),
                        max_size=6, unique_by=lambda kv: kv[0]).map(dict)

random_documents = st.fixed_dictionaries({}, optional={
    "name": st.one_of(st.text(max_size=8), scalars),
    "description": st.one_of(st.text(max_size=8), scalars),
    "seed": st.one_of(st.integers(-2, 2**33), scalars),
    "trials_per_cell": st.one_of(st.integers(-2, 2 * 10**7), scalars),
    "params": st.one_of(param_tables, junk),
    "grid": st.one_of(grids(), junk),
}) | st.dictionaries(st.one_of(st.sampled_from(study.TOP_KEYS), st.text(max_size=8)), junk,
                     max_size=5)

# Valid documents, then mutated: they reach the deeper checks (relations over the grid,
# overlaps of aliases) that random documents rarely get past the first key to.
VALID_KEYS = sorted((set(params.SPECS) - {"seed"}) | set(params.ALIASES))


def valid_value(key: str):
    spec = params.SPECS[params.ALIASES.get(key, (key,))[0]]
    if spec.is_choice:
        return st.sampled_from(spec.choices)
    if spec.integer:
        return st.integers(int(spec.lo), int(spec.hi))
    hi = spec.hi if math.isfinite(spec.hi) else spec.lo + 1e3
    return st.floats(spec.lo, hi, exclude_min=spec.lo_open, allow_nan=False)


def valid_axis(key: str):
    values = st.lists(valid_value(key), min_size=1, max_size=5, unique=True)
    spec = params.SPECS[params.ALIASES.get(key, (key,))[0]]
    if spec.is_choice or spec.integer:
        return values
    rng = st.fixed_dictionaries({"start": valid_value(key), "stop": valid_value(key),
                                 "num": st.integers(1, 6)}, optional={"log": st.booleans()})
    return values | rng


@st.composite
def valid_documents(draw):
    keys = draw(st.lists(st.sampled_from(VALID_KEYS), max_size=6, unique=True))
    cut = draw(st.integers(0, len(keys)))
    return {"name": draw(st.text(st.characters(exclude_characters="/\\\0"), min_size=1,
                                 max_size=8)),
            "seed": draw(st.integers(0, 2**32 - 1)),
            "trials_per_cell": draw(st.integers(1, 64)),
            "params": {k: draw(valid_value(k)) for k in keys[:cut]},
            "grid": {k: draw(valid_axis(k)) for k in keys[cut:]}}


@st.composite
def mutated_documents(draw):
    doc = draw(valid_documents())
    where = draw(st.sampled_from(["top", "params", "grid", "none"]))
    if where == "top":
        doc[draw(st.one_of(st.sampled_from(study.TOP_KEYS), st.text(max_size=6)))] = draw(junk)
    elif where == "params":
        doc["params"][draw(param_keys)] = draw(st.one_of(scalars, junk))
    elif where == "grid":
        key = draw(param_keys)
        doc["grid"][key] = draw(axis_spec(key))
    return doc


documents = st.one_of(random_documents, valid_documents(), mutated_documents())


@FUZZ
@given(doc=documents)
def test_any_study_document_is_accepted_or_refused_with_a_jaxsim_error(doc):
    try:
        s = study.from_dict(doc, source="fuzz.toml")
    except JaxsimError as e:
        assert "fuzz.toml" in str(e)
        event("refused")
        return
    event(f"accepted, {len(s.grid)} axes")
    assert isinstance(s, study.Study)
    assert 1 <= s.n_trials <= 2**32 and s.trials_per_cell >= 1
    assert all(1 <= len(v) <= study.MAX_AXIS for v in s.grid.values())


# --- sweep.plan on accepted studies ---------------------------------------------------------

PLAN_AXES = {
    "tau": st.sampled_from([0.0, 0.02, 0.05, 0.1, 0.14]),
    "tau_max": st.sampled_from([0.15, 0.2, 0.3, 1.0]),
    "duration": st.sampled_from([0.5, 1.0, 2.0, 10.0]),
    "dt": st.sampled_from([1e-4, 5e-4, 1e-3, 2e-3]),
    "L": st.sampled_from([1.0, 2.0, 5.0, 10.0, 40.0]),
    "G": st.sampled_from([0.0, 1e-3, 1e-2, 0.1]),
    "noise_std": st.sampled_from([0.0, 0.01, 0.03]),
    "trajectory": st.sampled_from(["bezier", "eight", "circle"]),
    "w_source": st.sampled_from(["oracle", "differentiator"]),
    "dtype": st.sampled_from(["float32", "float64"]),
}
# Pairs that static_for() once combined elementwise (test_plan_combines_every_pair_of_swept_
# delays_and_horizons); now in the property like every other pair.
ELEMENTWISE_PAIRS = ()

plan_grids = st.lists(st.sampled_from(sorted(PLAN_AXES)), min_size=0, max_size=3,
                      unique=True).flatmap(
    lambda names: st.fixed_dictionaries(
        {n: st.lists(PLAN_AXES[n], min_size=1, max_size=4, unique=True) for n in names}))


@FUZZ
@given(grid=plan_grids, tpc=st.integers(1, 50), seed=st.integers(0, 2**32 - 1),
       budget=st.integers(1, 2000), block=st.sampled_from([16, 256, 4096]))
def test_plan_of_an_accepted_study_works_or_refuses_and_honours_the_budget(grid, tpc, seed,
                                                                           budget, block):
    assume(not any(pair <= set(grid) for pair in ELEMENTWISE_PAIRS))
    # a long tau_max where it is not swept: some blocks then exceed the delay-line limit
    doc = {"name": "p", "seed": seed, "trials_per_cell": tpc,
           "params": {"tau_max": 10.0} if "tau_max" not in grid else {}, "grid": grid}
    try:
        s = study.from_dict(doc, source="plan.toml")
    except JaxsimError:
        event("study refused")
        return
    try:
        pl = plan.plan(s, max_trials=budget, block=block)
    except JaxsimError as e:
        event("plan refused")
        msg = str(e)
        if s.n_trials > budget:
            assert f"{s.n_trials} trials is more than --max-trials {budget}" in msg
        else:
            assert "delay lines" in msg and f"block of {block}" in msg
        return
    assert s.n_trials <= budget
    assert pl.shape == s.shape and len(pl.fingerprint()) == 64
    # one scan covers the longest horizon of the grid, one delay line its longest delay
    values = {k: np.atleast_1d(s.grid.get(k, s.resolved[k])).astype(float)
              for k in ("duration", "dt", "tau", "tau_max")}
    longest = max(values["tau"].max(), values["tau_max"].max())
    for static in pl.statics.values():
        assert static.n_steps == int(params.n_steps(values["duration"].max(),
                                                    values["dt"].min(), static.dtype))
        assert static.slots == params.delay_slots(longest, values["dt"].min())


def test_plan_combines_every_pair_of_swept_delays_and_horizons():
    s = study.from_dict({"grid": {"duration": [1.0, 2.0], "dt": [1e-3, 2e-3]}})
    (static,) = plan.plan(s).statics.values()
    assert static.n_steps == 2000  # the longest horizon over the grid: 2 s at 1 ms
    s = study.from_dict({"grid": {"tau": [0.05, 0.1, 0.2], "tau_max": [0.2, 0.3]}})
    (static,) = plan.plan(s).statics.values()
    assert static.slots >= math.ceil(0.3 / 1e-3)


# --- --set ------------------------------------------------------------------------------------

VALUE_TEXTS = ["0", "1", "-1", "0.1", " 0.1 ", "1e-3", "1e999", "-1e999", "inf", "-inf", "nan",
               "NaN", "Infinity", "1_000", "0x10", "1,5", "", " ", "true", "None", "3600",
               "3600.0000001", "4294967295", "4294967296", "1.5", "١٢", "\0", "10" * 200,
               "bezier", "eight", "differentiator", "float64", " oracle "]


def set_value_texts(key: str):
    texts = st.one_of(st.sampled_from(VALUE_TEXTS), st.text(max_size=10))
    if key in VALID_KEYS:  # often a valid value, written as a user would
        texts |= valid_value(key).map(str)
    return texts


set_pairs = st.lists(param_keys.map(str.strip).flatmap(
    lambda k: st.tuples(st.just(k), set_value_texts(k))), max_size=4)


@FUZZ
@given(pairs=set_pairs)
def test_any_set_values_are_accepted_or_refused_with_a_jaxsim_error(pairs):
    try:
        values = cli.parse_sets(pairs)
        resolved = params.resolve(values, where="--set")
    except JaxsimError as e:
        assert str(e).startswith("--set")
        event("refused")
        return
    event("accepted")
    assert set(resolved) == set(params.SPECS)
    for k, v in resolved.items():
        if isinstance(v, float):
            assert not math.isnan(v) and (math.isfinite(v) or params.SPECS[k].allow_inf), k
    # the same values as overrides of a study ([params] replaced, grid checked against them)
    try:
        study.from_dict({"grid": {"G": [0.0, 0.01]}}, overrides=values)
    except JaxsimError:
        pass


def test_set_seed_overrides_the_seed_of_a_study():
    s = study.from_dict({"seed": 1}, overrides=cli.parse_sets([("seed", "3")]))
    assert s.seed == 3


# --- TOML text through study.load --------------------------------------------------------------

TOML_VALUES = ["1", "0", "-1", "0.1", "1e-3", "3.0", "1e400", "inf", "-inf", "nan", "+nan",
               "true", "false", '"bezier"', '"x"', "''", "[]", "[1, 2]", "[0.1, 0.1]",
               '[1, "a"]', "[[1], 2]", "{}", "{ start = 0.01, stop = 0.2, num = 3 }",
               "{ start = 0.01, stop = 0.2, num = 1000 }",  # long, yet cheap if coupled
               "{ start = 1, stop = 10, num = 3, log = true }", "{ start = 0, stop = 1 }",
               "1979-05-27", "07:32:00", "1979-05-27T07:32:00Z", "0x1F", "1_000",
               "99999999999999999999"]
TOML_KEYS = ["name", "seed", "trials_per_cell", "description", "nmae", "tau", "L", "L1",
             "dt", "duration", "tau_max", "tau_hat0", "trajectory", "w_source", "dtype", "k1",
             '"quoted key"', "a.b"]
TOML_HEADERS = ["[params]", "[grid]", "[[grid]]", "[grid.tau]", "[params.L]", "[other]", "["]
BYTE_JUNK = [b"\xff\xfe", b"\xc3\x28", b"\xed\xa0\x80", b"\xef\xbb\xbf", b"\x00", b"\x80",
             b"= =", b'"unterminated', b"\r\n", b"\t"]

toml_line = st.one_of(
    st.tuples(st.sampled_from(TOML_KEYS), st.sampled_from(TOML_VALUES)).map(
        lambda kv: f"{kv[0]} = {kv[1]}".encode()),
    st.sampled_from(TOML_HEADERS).map(str.encode),
    st.sampled_from(BYTE_JUNK),
    st.binary(max_size=12),
    st.text(max_size=12).map(lambda t: t.encode("utf-8", "surrogatepass")),
)


def to_toml(doc) -> str:
    """A valid document as TOML text (the subset of TOML that valid_documents produces)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(map(value, v)) + "]"
        return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"

    lines = [f"{k} = {value(doc[k])}" for k in ("name", "seed", "trials_per_cell")]
    for table in ("params", "grid"):
        lines += [f"[{table}]"] + [f"{k} = {value(v)}" for k, v in doc[table].items()]
    return "\n".join(lines) + "\n"


@st.composite
def mutated_toml(draw):
    """A valid study file, then a few byte-level edits: lines dropped, swapped for junk or
    duplicated, bytes inserted, or the file cut short."""
    lines = to_toml(draw(valid_documents())).encode().split(b"\n")
    for _ in range(draw(st.integers(0, 3))):
        i = draw(st.integers(0, len(lines)))
        edit = draw(st.sampled_from(["drop", "junk", "dup", "insert", "cut"]))
        if edit == "drop" and i < len(lines):
            del lines[i]
        elif edit == "junk":
            lines.insert(i, draw(toml_line))
        elif edit == "dup" and i < len(lines):
            lines.insert(i, lines[i])
        elif edit == "insert" and i < len(lines):
            j = draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:j] + draw(st.sampled_from(BYTE_JUNK)) + lines[i][j:]
        elif edit == "cut":
            data = b"\n".join(lines)
            lines = data[:draw(st.integers(0, len(data)))].split(b"\n")
    return b"\n".join(lines)


toml_texts = st.one_of(st.lists(toml_line, max_size=12).map(lambda ls: b"\n".join(ls)),
                       valid_documents().map(lambda d: to_toml(d).encode()), mutated_toml())


@FUZZ
@given(data=toml_texts)
def test_any_study_file_bytes_are_accepted_or_refused_with_a_jaxsim_error(data,
                                                                           tmp_path_factory):
    path = tmp_path_factory.getbasetemp() / "fuzz.toml"
    path.write_bytes(data)
    try:
        s = study.load(path)
    except JaxsimError as e:
        assert str(path) in str(e)
        event("refused")
        return
    event("accepted")
    assert s.n_trials >= 1 and s.source == str(path)


@pytest.mark.parametrize("raw", [
    b"\xff\xfe\x00n\x00a",  # UTF-16 with a BOM
    b'name = "caf\xe9"',  # Latin-1
    b"name = \"x\"\n[params]\ntau = 0.1\xc3\x28\n",  # broken UTF-8 mid-file
    b"\xed\xa0\x80 = 1",  # an encoded surrogate
])
def test_study_file_that_is_not_utf8_is_refused_in_one_line(raw, tmp_path, capsys):
    path = tmp_path / "bytes.toml"
    path.write_bytes(raw)
    out = tmp_path / "o.h5"
    rc, _, err = jaxsim(capsys, "sweep", path, "-o", out, "--quiet")
    assert rc == 2 and "cannot read the study file" in one_line(err)
    assert not out.exists()


BIG = "1" + "0" * 400  # tomllib reads arbitrarily long integers


@pytest.mark.parametrize("text", [
    f"[params]\nduration = {BIG}\n",
    f"[grid]\nduration = [1, {BIG}]\n",
    f"[grid]\nL = {{ start = 1, stop = {BIG}, num = 2 }}\n",
    f"[grid]\nG = [-{BIG}]\n",
], ids=["params", "grid-list", "grid-range", "grid-negative"])
def test_integers_beyond_float_range_are_refused(text, tmp_path, capsys):
    path = tmp_path / "big.toml"
    path.write_text(text)
    with pytest.raises(JaxsimError, match="out of range|not finite"):
        study.load(path)
    rc, _, err = jaxsim(capsys, "sweep", path, "-o", tmp_path / "o.h5", "--quiet")
    assert rc == 2 and str(path) in one_line(err)


# --- huge grids are refused cheaply -----------------------------------------------------------

def test_grid_over_2_32_trials_is_refused_by_the_loader():
    grid = {k: {"start": 1.0, "stop": 100.0, "num": 100_000} for k in ("L1", "L2")}
    with pytest.raises(JaxsimError, match="more than 2\\^32 trials"):
        study.from_dict({"trials_per_cell": 1000, "grid": grid})


def test_cell_count_does_not_overflow():
    grid = {k: {"start": 1.0, "stop": 100.0, "num": 65536} for k in ("L1", "L2", "L3", "k1")}
    with pytest.raises(JaxsimError, match="2\\^32"):
        s = study.from_dict({"grid": grid})
        plan.plan(s)  # must not be reached; if it is, it must refuse at least


MEMORY_PROBE = textwrap.dedent("""
    import resource, sys
    resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))  # far less than the grid
    from jaxsim.engine import study
    from jaxsim import JaxsimError
    doc = {"grid": {"tau": {"start": 0.0, "stop": 1.0, "num": 100000},
                    "dt": {"start": 1e-3, "stop": 1e-2, "num": 100000}}}  # 1e10 cells
    try:
        study.from_dict(doc)
        print("ACCEPTED")
    except JaxsimError as e:
        print("REFUSED", e)
    except BaseException as e:
        print("ESCAPED", type(e).__name__, e)
""")


def test_huge_coupled_grid_is_refused_without_allocating_it():
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-c", MEMORY_PROBE], capture_output=True, text=True,
                       env=env, timeout=60)
    assert r.stdout.startswith("REFUSED"), r.stdout + r.stderr
    assert "2^32" in r.stdout


# =============================================================================================
# 2. Injected faults, end to end through the CLI
# =============================================================================================

TINY = """\
name = "tiny2x2"
seed = 3
trials_per_cell = 2
[params]
duration = 0.5
[grid]
tau = [0.05, 0.1]
L = [5, 10]
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """(study file, a complete sweep file of it): 2 x 2 cells x 2 trials of 0.5 s."""
    d = tmp_path_factory.mktemp("tiny")
    src = d / "tiny.toml"
    src.write_text(TINY)
    out = d / "tiny.h5"
    assert cli.main(["sweep", str(src), "-o", str(out), "--quiet", "--block", "16",
                     "--devices", "1"]) == 0
    return src, out


@pytest.fixture
def regular_file(tmp_path):
    p = tmp_path / "file.txt"
    p.write_text("not a directory")
    return p


def test_output_under_a_regular_file_exits_2_and_writes_nothing(tiny, regular_file, tmp_path,
                                                                capsys):
    src, sweep_file = tiny
    for argv in (["sweep", src, "-o", regular_file / "out.h5", "--quiet"],
                 ["sweep", src, "-o", regular_file / "sub" / "out.h5", "--quiet",
                  "--overwrite"],
                 ["plot", sweep_file, "-o", regular_file / "map.png"]):
        rc, _, err = jaxsim(capsys, *argv)
        line = one_line(err)
        assert rc == 2 and line.startswith(f"jaxsim {argv[0]}: error: {argv[3]}")
        assert "cannot write" in line
    assert regular_file.read_text() == "not a directory"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


def test_simulate_to_an_unwritable_output_exits_2(regular_file, tmp_path, capsys):
    rc, _, err = jaxsim(capsys, "simulate", "--set", "duration=0.05", "-o",
                        regular_file / "run.h5")
    assert rc == 2 and "cannot write here" in one_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc")
def test_output_in_proc_exits_2(tiny, capsys):
    rc, _, err = jaxsim(capsys, "sweep", tiny[0], "-o", "/proc/nope/x.h5", "--quiet")
    assert rc == 2 and "/proc/nope/x.h5: cannot write here" in one_line(err)


def test_unwritable_output_as_the_user_sees_it(tiny, regular_file):
    """The same fault in a real process: status 2, one line, no traceback on stderr."""
    r = subprocess.run([sys.executable, "-m", "jaxsim", "sweep", str(tiny[0]), "-o",
                        str(regular_file / "out.h5"), "--quiet"], capture_output=True,
                       text=True, env={**os.environ, "JAX_PLATFORMS": "cpu"}, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "cannot write here" in one_line(r.stderr) and r.stdout == ""


def test_overwrite_onto_a_directory_exits_2(tiny, tmp_path, capsys):
    target = tmp_path / "adir"
    target.mkdir()
    rc, _, err = jaxsim(capsys, "sweep", tiny[0], "-o", target, "--quiet", "--overwrite")
    assert rc == 2 and str(target) in one_line(err)
    assert target.is_dir() and not list(tmp_path.glob("*.part"))


# --- damaged result files ----------------------------------------------------------------------

def _truncate(path):
    os.truncate(path, os.path.getsize(path) // 2)


def _empty(path):
    path.write_bytes(b"")


def _edit(fn):
    def apply(path):
        with h5py.File(path, "r+") as f:
            fn(f)
    return apply


def _wrong_shape_done(f):
    del f["done"]
    f["done"] = np.zeros(3, bool)


def _unfinished_without_t_conv(f):
    f["done"][0, 0] = False
    f.attrs["complete"] = False
    del f["t_conv"]


def _replace_by_directory(path):
    path.unlink()
    path.mkdir()


def _run_file_without_data(path):
    with h5py.File(path, "w") as f:  # what simulate writes, less everything but its kind
        f.attrs["jaxsim_kind"] = "run"


DAMAGE = {  # name → (how, what the single error line must contain)
    "truncated": (_truncate, "cannot open the HDF5 file"),
    "zero-byte": (_empty, "not an HDF5 file"),
    "directory": (_replace_by_directory, "not an HDF5 file"),
    "no-jaxsim_kind": (_edit(lambda f: f.attrs.__delitem__("jaxsim_kind")), "not a jaxsim"),
    "other-fingerprint": (_edit(lambda f: f.attrs.__setitem__("fingerprint", "0" * 64)),
                          "another study"),
    "no-fingerprint": (_edit(lambda f: f.attrs.__delitem__("fingerprint")), "another study"),
    "no-done": (_edit(lambda f: f.__delitem__("done")), "done"),
    "no-axes-attr": (_edit(lambda f: f.attrs.__delitem__("axes")), "axes"),
    "no-axis-dataset": (_edit(lambda f: f.__delitem__("L")), "L"),
    "done-wrong-shape": (_edit(_wrong_shape_done), "done"),
    "no-t_conv-unfinished": (_edit(_unfinished_without_t_conv), "t_conv"),
    "empty-run-file": (_run_file_without_data, ""),  # (per command: FRAGMENT below)
}
FRAGMENT = {("empty-run-file", "resume"): "not a jaxsim sweep file",
            ("empty-run-file", "plot"): "damaged jaxsim run file: no dataset 't'"}


def _bug(reason):
    """Was a strict xfail while the bug lived; the reason stays as the case's history."""
    return ()


_TB = "KeyError escapes as a traceback (exit 1): "
CASES = [  # (damage, command, expected exit status)
    *[(d, c, 2) for d in ("truncated", "zero-byte", "directory", "no-jaxsim_kind")
      for c in ("resume", "info", "plot")],
    ("other-fingerprint", "resume", 2), ("other-fingerprint", "info", 0),
    ("other-fingerprint", "plot", 0), ("no-fingerprint", "resume", 2),
    pytest.param("no-done", "resume", 2, marks=_bug(_TB + "sweep.execute reads f['done'] "
                                                    "(after the fingerprint check)")),
    pytest.param("no-done", "info", 2, marks=_bug(_TB + "summary.info reads f['done']")),
    pytest.param("no-done", "plot", 2, marks=_bug(_TB + "plots.load reads f['done']")),
    pytest.param("no-axes-attr", "resume", 2, marks=_bug(
        "sweep --resume --quiet exits 0 and marks the damaged file complete: nothing checks "
        "the 'axes' attribute (and without --quiet sweep.summary raises KeyError)")),
    pytest.param("no-axes-attr", "info", 2, marks=_bug(_TB + "summary.info reads "
                                                       "f.attrs['axes']")),
    pytest.param("no-axes-attr", "plot", 2, marks=_bug(_TB + "plots.load reads "
                                                       "f.attrs['axes']")),
    pytest.param("no-axis-dataset", "resume", 2, marks=_bug(
        "sweep --resume exits 0 on a file whose axis dataset 'L' is gone")),
    pytest.param("no-axis-dataset", "info", 2, marks=_bug(_TB + "summary.info reads f['L']")),
    pytest.param("no-axis-dataset", "plot", 2, marks=_bug(_TB + "plots.load reads f['L']")),
    pytest.param("done-wrong-shape", "resume", 2, marks=_bug(
        "IndexError escapes from sweep.work (boolean index did not match, 4 vs 3)")),
    pytest.param("done-wrong-shape", "info", 2, marks=_bug(
        "info exits 0 and reports 'cells done: 0 of 3 — complete' for a 2 x 2 study")),
    pytest.param("done-wrong-shape", "plot", 2, marks=_bug(
        "IndexError escapes from plots.load (too many indices for array)")),
    pytest.param("no-t_conv-unfinished", "resume", 2, marks=_bug(
        _TB + "sweep.write writes f['t_conv'] after the block has been computed")),
    ("empty-run-file", "resume", 2), ("empty-run-file", "plot", 2),
    pytest.param("empty-run-file", "info", 2, marks=_bug(_TB + "summary.info reads f['t'] of "
                                                         "a run file")),
]


@pytest.mark.slow
@pytest.mark.parametrize("damage, command, status", CASES)
def test_damaged_sweep_file(damage, command, status, tiny, tmp_path, capsys):
    src, good = tiny
    path = tmp_path / "damaged.h5"
    shutil.copy(good, path)
    how, fragment = DAMAGE[damage]
    fragment = FRAGMENT.get((damage, command), fragment)
    how(path)
    argv = {"resume": ["sweep", src, "-o", path, "--resume", "--quiet", "--block", "16",
                       "--devices", "1"],
            "info": ["info", path],
            "plot": ["plot", path, "-o", tmp_path / "map.png"]}[command]
    rc, out, err = jaxsim(capsys, *argv)
    assert rc == status, (out, err)
    if status == 2:
        line = one_line(err)
        assert line.startswith(f"jaxsim {argv[0]}: error: {path}: ") and fragment in line
        assert not (tmp_path / "map.png").exists()
    else:
        assert "Traceback" not in err


# =============================================================================================
# 3. Numerical faults stay inside their trial
# =============================================================================================

SCENARIOS = {  # name → (fixed params, the diverging axis: [healthy value, diverging value])
    # L·τ = 4 > π/2: the position error passes diverge_pos after about 1.5 s
    "too-far": ({"duration": 3.0, "tau_known": 1}, ("L", [10, 40])),
    # k2 = 1e6 with forward Euler: the state overflows to non-finite within a few steps,
    # before the position error passes a diverge_pos of 1e30
    "non-finite": ({"duration": 1.0, "tau_known": 1, "diverge_pos": 1e30},
                   ("k2", [25, 1e6])),
}
MAY_BE_INF = {"t_conv", "t_tau", "t_div", "rms_error",  # documented: +inf = "never"/"diverged"
              "growth_rate", "mode_rate"}  # +inf diverged, −inf decayed below rounding (edge.md)


def _study_text(fixed, axis, values):
    lines = ['name = "div"', "seed = 11", "trials_per_cell = 4", "[params]"]
    lines += [f"{k} = {v!r}" for k, v in fixed.items()]
    lines += ["[grid]", f"{axis} = {values!r}"]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def diverging(tmp_path_factory):
    """name → (file with [healthy, diverging] cells, file with the healthy cell only)."""
    cache = {}

    def get(name):
        if name not in cache:
            d = tmp_path_factory.mktemp(name)
            fixed, (axis, values) = SCENARIOS[name]
            paths = []
            for tag, vals in (("both", values), ("healthy", values[:1])):
                src = d / f"{tag}.toml"
                src.write_text(_study_text(fixed, axis, vals))
                out = d / f"{tag}.h5"
                assert cli.main(["sweep", str(src), "-o", str(out), "--quiet", "--block",
                                 "16", "--devices", "1"]) == 0
                paths.append(out)
            cache[name] = tuple(paths)
        return cache[name]
    return get


def _read(path):
    with h5py.File(path, "r") as f:
        return {k: f[k][()] for k in f}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_diverging_trials_do_not_touch_their_block_neighbours(name, diverging):
    both, healthy = map(_read, diverging(name))
    duration = SCENARIOS[name][0]["duration"]
    # the diverging cell: every trial diverged, at a finite time inside the run
    assert both["diverged"][1].all() and not both["stable"][1].any()
    assert np.all(np.isfinite(both["t_div"][1]))
    assert np.all((both["t_div"][1] > 0) & (both["t_div"][1] < duration))
    assert np.all(np.isinf(both["rms_error"][1]))
    assert both["diverged_fraction"].tolist() == [0.0, 1.0]
    # the healthy cell shared its block with them, and is bit-identical to a run without them
    assert not both["diverged"][0].any() and both["stable"][0].all()
    assert np.all(np.isinf(both["t_div"][0]))
    for k in (*OUTCOME_FIELDS, "stable_fraction", "diverged_fraction", "t_conv_median",
              "t_conv_p90", "t_tau_median", "done"):
        np.testing.assert_array_equal(both[k][0], healthy[k][0], err_msg=k)


@pytest.mark.parametrize("name", [
    "too-far",
    "non-finite",
])
def test_no_nan_in_per_trial_outcomes_and_inf_only_where_documented(name, diverging):
    d = _read(diverging(name)[0])
    for k in OUTCOME_FIELDS:
        v = d[k]
        if v.dtype.kind != "f":
            continue
        assert not np.isnan(v).any(), f"{k} has NaN: {v.tolist()}"
        if k not in MAY_BE_INF:
            assert np.isfinite(v).all(), f"{k} has inf: {v.tolist()}"
    for k in ("stable_fraction", "diverged_fraction", "t_conv_median", "t_conv_p90",
              "t_tau_median"):
        assert not np.isnan(d[k]).any(), k  # every cell is done: no NaN in the maps either


# =============================================================================================
# 4. Bounded work
# =============================================================================================

def test_max_trials_refusal_names_the_numbers_and_how_to_proceed(tiny, tmp_path, capsys):
    out = tmp_path / "o.h5"
    rc, _, err = jaxsim(capsys, "sweep", tiny[0], "-o", out, "--quiet", "--max-trials", "7")
    line = one_line(err)
    assert rc == 2 and "4 cells × 2 trials = 8 trials is more than --max-trials 7" in line
    assert "shrink the grid or raise --max-trials" in line
    assert not out.exists() and not list(tmp_path.iterdir())
    s = study.load(tiny[0])
    assert plan.plan(s, max_trials=8).shape == (2, 2)  # the budget is inclusive


def test_default_budget_refuses_a_billion_trials_up_front(tmp_path, capsys):
    src = tmp_path / "big.toml"
    src.write_text('name = "big"\ntrials_per_cell = 10000\n[grid]\n'
                   "L = { start = 1, stop = 20, num = 100000 }\n")
    out = tmp_path / "big.h5"
    rc, _, err = jaxsim(capsys, "sweep", src, "-o", out, "--quiet")
    line = one_line(err)
    assert rc == 2 and "100000 cells × 10000 trials = 1000000000 trials" in line
    assert f"--max-trials {plan.DEFAULT_MAX_TRIALS}" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.toml"]


LONG_DELAY = """\
name = "long_delay"
trials_per_cell = 2
[params]
duration = 1e-4
dt = 1e-5
tau_max = 10.0
tau_hat0 = 0.0
[grid]
tau = [0.1, 10.0]
"""


def test_delay_lines_that_do_not_fit_are_refused_up_front_with_the_numbers(tmp_path, capsys):
    src = tmp_path / "long.toml"
    src.write_text(LONG_DELAY)
    out = tmp_path / "long.h5"
    # an explicit --block: the default shrinks for small studies (and would fit here)
    rc, _, err = jaxsim(capsys, "sweep", src, "-o", out, "--quiet", "--block", "256")
    line = one_line(err)
    slots = params.delay_slots(10.0, 1e-5)
    assert slots == 2**20
    gib = slots * 256 * 7 * 4 / 2**30
    assert rc == 2 and f"delay lines of {slots} slots, {gib:.1f} GiB per block of 256 trials" \
        in line
    assert f"limit {plan.MAX_LINE_BYTES / 2**30:.0f} GiB" in line
    assert "raise dt, lower the delays, or use a smaller --block" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["long.toml"]
    # the advice works: a smaller block fits (planned only; running it would be long)
    assert plan.plan(study.load(src), block=16).statics


def test_a_huge_block_is_refused_by_the_same_limit(tiny, tmp_path, capsys):
    out = tmp_path / "o.h5"
    rc, _, err = jaxsim(capsys, "sweep", tiny[0], "-o", out, "--quiet", "--block", "100000000")
    assert rc == 2 and "per block of 100000000 trials" in one_line(err)
    assert not out.exists()


def test_delay_line_limit_holds_for_every_dtype_of_a_dtype_axis():
    base = {"params": {"duration": 0.5, "dt": 1e-5}, "grid": {"tau": [0.1, 2.0]}}
    fixed = study.from_dict({**base, "params": {**base["params"], "dtype": "float64"}})
    with pytest.raises(JaxsimError, match="3.5 GiB"):
        plan.plan(fixed, block=256)
    swept = study.from_dict({**base, "grid": {**base["grid"],
                                              "dtype": ["float32", "float64"]}})
    with pytest.raises(JaxsimError, match="3.5 GiB"):
        plan.plan(swept, block=256)
