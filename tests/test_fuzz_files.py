"""Property-based fuzzing of every kind of file a user gives armtrack (issue: bad input).

Kinds: scenario, sweep and cell TOML files (mutations of every shipped file in
scenarios/), robot model TOML files (every zoo model), URDF files, trajectory
CSV files, run logs (runlog.json + runlog.npz) and verification folders (read
by ``armtrack export``).  Every malformed file ends in one clear InputError
naming the file (and the field), or loads -- and a scenario that loads also
runs for a few control steps, ending normally or in an ArmtrackError (a
NumericalError is fine) -- never another exception, never a NumPy overflow
warning.  A few end-to-end CLI checks confirm the one-line message, exit
status 2 and no output folder.  Also: nothing is written outside the output
folder, whatever the names inside the files say.

Generated bad files (``max_examples`` x parametrized cases, all derandomized):
see ``N_*`` below; ``test_fuzz_budget`` asserts they sum to at least 1,000.
"""

import collections
import copy
import datetime
import hashlib
import io
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tomllib
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings, strategies as st

from armtrack.errors import ArmtrackError, InputError

ROOT = Path(__file__).resolve().parents[1]
SCEN_DIR = ROOT / "scenarios"
ZOO_DIR = ROOT / "src" / "armtrack" / "robot" / "zoo"
CELL = tomllib.loads((SCEN_DIR / "seed003_cell.toml").read_text())

#: Hypothesis settings shared by every fuzz test: reproducible (derandomized, no
#: example database), no deadline (the first examples pay for imports / JIT).
FUZZ = dict(deadline=None, derandomize=True, database=None,
            suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                   HealthCheck.filter_too_much, HealthCheck.data_too_large])


def _kind(doc: dict) -> str:
    if "scenario" in doc:
        return "sweep"
    if {"workpiece", "obstacles", "paint", "checks"} & set(doc):
        return "cell"
    return "scenario"


SHIPPED = {p.name: tomllib.loads(p.read_text("utf-8")) for p in sorted(SCEN_DIR.glob("*.toml"))}
SCENARIOS = [n for n, d in SHIPPED.items() if _kind(d) == "scenario"]
SWEEPS = [n for n, d in SHIPPED.items() if _kind(d) == "sweep"]
CELLS = [n for n, d in SHIPPED.items() if _kind(d) == "cell"]
ZOO = sorted(p.name for p in ZOO_DIR.glob("*.toml"))

# Examples per case (the count of generated bad files is the sum over the tests).
# ARMTRACK_FUZZ_SCALE=10 runs ten times as many (a deeper local search; CI uses 1).
_SCALE = float(os.environ.get("ARMTRACK_FUZZ_SCALE", "1"))
N_SCENARIO = int(100 * _SCALE)      # x 2 len(SCENARIOS): each shipped scenario file and its augmented variant
N_SWEEP_FILE = int(80 * _SCALE)     # x len(SWEEPS)
N_CELL_FILE = int(150 * _SCALE)     # x len(CELLS)
N_CELL_DICT = int(250 * _SCALE)
N_ZOO = int(40 * _SCALE)            # x len(ZOO) zoo models
N_URDF = int(200 * _SCALE)
N_CSV = int(120 * _SCALE)
N_CSV_HUGE = int(60 * _SCALE)
N_SWEEP = int(80 * _SCALE)
N_RUNLOG = int(90 * _SCALE)
N_VERIFIED = int(90 * _SCALE)


# ------------------------------------------------------------------ generic TOML mutations
LONG = "x" * 5000
LONG_NAMES = ["n" * 5000 + ".toml", "d/" * 2500 + "m.urdf", "c" * 300 + ".csv", "a\x00b.toml", "é‮" * 100,
              "/", ".", "..", "nonexistent.toml", " "]
_BAD_VALUES = [True, False, 10 ** 400, -(10 ** 400), "xxxx", "é‮", "", LONG, {"a": 1}, {}, [], [[]], 1e308, -1e308,
               1e10, -1e10, -1, -0.5, 0, 0.0, 1e-300, 10 ** 30, -(10 ** 30), 2 ** 63 - 1, math.nan, math.inf, -math.inf,
               datetime.date(2024, 1, 1), datetime.time(12, 0), [1.0], [[1.0, 2.0]], ["a", "b"], [math.nan, 1.0],
               [1e308, 1e308, 1e308], [True], "1.0", "planar2", "elbow3.toml", "rk4", "circle", "pd"]
_MUTATIONS = ([("delete",), ("unknown",), ("longer",), ("shorter",), ("nest",), ("negate",), ("scale",),
               ("mul", 10.0), ("mul", 1e3), ("mul", 1e6), ("mul", 1e-3), ("mul", 1e-9), ("mul", 0.0), ("mul", -2.0),
               ("set", 1e9), ("set", -1e9), ("set", 1.0000001e9), ("set", 1e6), ("set", 1e-12), ("set", 1),
               ("set", 2), ("set", 100000),
               ("deep", "a", 40), ("deep", "a", 600), ("deep", "a", 5000), ("deep", "t", 600), ("deep", "t", 5000),
               ("deep", "i", 400), ("deep", "i", 5000)]
              + [("set", v) for v in _BAD_VALUES] + [("set", v) for v in LONG_NAMES])

MUTATION = st.one_of(
    st.sampled_from(_MUTATIONS),
    st.floats(allow_nan=True, allow_infinity=True).map(lambda x: ("set", x)),
    st.integers(-(2 ** 70), 2 ** 70).map(lambda x: ("set", x)),
    st.text(max_size=6).map(lambda s: ("set", s)),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=7).map(lambda v: ("set", v)),
)


def _doc_paths(d, prefix=()):
    """Every key and array element of a parsed TOML document, as a path tuple; () is the root."""
    if prefix == ():
        yield ()
    items = d.items() if isinstance(d, dict) else enumerate(d)
    for k, v in items:
        p = prefix + (k,)
        yield p
        if isinstance(v, (dict, list)):
            yield from _doc_paths(v, p)


def _map_num(v, f):
    if isinstance(v, bool):
        return not v
    if isinstance(v, (int, float)):
        return f(v)
    if isinstance(v, list):
        return [_map_num(x, f) for x in v]
    if isinstance(v, dict):
        return {k: _map_num(x, f) for k, x in v.items()}
    return v


def _mutate(doc, path, mut):
    """A mutated deep copy of ``doc``: ``mut`` applied at ``path``."""
    d = copy.deepcopy(doc)
    kind = mut[0]
    if path == () or kind == "unknown":
        cur = d
        for k in path:
            cur = cur[k]
        (cur if isinstance(cur, dict) else d)["zz_unknown_key"] = 1
        return d
    parent = d
    for k in path[:-1]:
        parent = parent[k]
    key = path[-1]
    cur = parent.get(key) if isinstance(parent, dict) else parent[key]
    if kind == "delete":
        del parent[key]
        return d
    if kind == "longer":
        new = cur + cur[-1:] if isinstance(cur, list) and cur else [cur, cur]
    elif kind == "shorter":
        new = cur[:-1] if isinstance(cur, list) else []
    elif kind == "nest":
        new = [cur]
    elif kind == "negate":
        new = _map_num(cur, lambda x: -x if x else -1)
    elif kind == "scale":
        new = _map_num(cur, lambda x: x * 1e300 if x else 1e300)
    elif kind == "mul":
        new = _map_num(cur, lambda x: type(x)(x * mut[1]) if isinstance(x, float) or mut[1] >= 1 else x * mut[1])
    elif kind == "deep":
        new = f"__fuzz_deep_{mut[1]}_{mut[2]}__"
    else:
        new = mut[1]
    parent[key] = new
    return d


def _toml_text(d) -> str:
    """The TOML text of a mutated document, with deep-nesting markers expanded."""
    text = tomli_w.dumps(d)
    while "__fuzz_deep_" in text:
        i = text.index('"__fuzz_deep_')
        j = text.index('__"', i) + 3
        kind, depth = re.fullmatch(r"__fuzz_deep_([ati])_(\d+)__", text[i + 1:j - 1]).groups()
        n = int(depth)
        # a: nested arrays, t: nested inline tables, i: an integer of n digits (Python refuses > 4300)
        deep = {"a": "[" * n + "1" + "]" * n, "t": "{ a = " * n + "1" + " }" * n, "i": "1" * n}[kind]
        text = text[:i] + deep + text[j:]
    return text


def _toml_path(path) -> str:
    """('links', 2, 'mass') -> 'links[2].mass'."""
    out = ""
    for k in path:
        out += f"[{k}]" if isinstance(k, int) else (f".{k}" if out else k)
    return out


def _check_error(e: InputError, f: Path, text: str = "", toml: bool = False):
    """The rule: one line naming the file (and, for a value in a TOML file, the field)."""
    msg = str(e)
    assert "\n" not in msg and "\r" not in msg, msg
    assert len(msg) < 2000, msg[:300]
    assert e.file, f"no file named: {msg}"
    if Path(e.file) == f or Path(e.file).name == f.name:
        # A problem in this file: a parse error, or a value at a field.
        if toml:
            assert e.path or "invalid TOML" in msg or "UTF-8" in msg, msg
    else:
        # A file this one names (a model, a cell, a CSV reference, ...).
        name = Path(e.file).name
        assert name in text or name[:20] in text or f.parent in Path(e.file).parents, msg


#: Outcomes per file kind ("refused", "loaded", "ran", "run error"); ARMTRACK_FUZZ_STATS=1 prints them.
STATS = collections.Counter()


@pytest.fixture(scope="module", autouse=True)
def _print_stats():
    yield
    if os.environ.get("ARMTRACK_FUZZ_STATS"):
        for k in sorted(STATS):
            print(f"{k}: {STATS[k]}", file=sys.stderr)


@pytest.fixture(autouse=True)
def _warnings_are_errors():
    """No NumPy overflow / invalid-value warnings: absurd values are refused first."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        yield


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A copy of scenarios/ where mutated files are written (their relative paths still resolve)."""
    d = tmp_path_factory.mktemp("fuzz_work")
    for p in SCEN_DIR.iterdir():
        if p.is_file():
            shutil.copy(p, d / p.name)
    return d


def _draw_mutation(data, doc, paths):
    path = data.draw(st.sampled_from(paths), label="path")
    mut = data.draw(MUTATION, label="mutation")
    return _mutate(doc, path, mut)


def _write_mutated(f: Path, d) -> str | None:
    try:
        text = _toml_text(d)
    except (TypeError, ValueError):
        return None
    f.write_text(text, encoding="utf-8")
    return text


def _load_mutated(data, doc, paths, f, load, refused=None):
    """Draw one mutation of ``doc``, write it to ``f`` and load it: the loaded object, or None
    when the mutation could not be written or was refused (the refusal checked by ``_check_error``)."""
    text = _write_mutated(f, _draw_mutation(data, doc, paths))
    if text is None:
        return None
    try:
        return load(f)
    except InputError as e:
        if refused:
            STATS[refused] += 1
        _check_error(e, f, text, toml=True)
        return None


# ------------------------------------------------------------------ scenarios
def _run_briefly(spec):
    """Simulate a validated scenario for a few control steps; only ArmtrackErrors may end it."""
    from armtrack.experiments.scenario import metrics_of, simulate_scenario
    from armtrack.verify.cell import load_cell

    period = 1.0 / spec["controller"]["rate"] if "rate" in spec["controller"] else spec["dt"]
    spec = copy.deepcopy(spec)
    # Three control steps -- or, for a slow controller, at least three plant steps and at most 20 ms.
    spec["duration"] = min(spec["duration"], max(3 * spec["dt"], min(3 * period, 0.02)))
    try:
        sc, log = simulate_scenario(spec)
        met = metrics_of(sc, log)
        assert met["unit"] in ("m", "rad")
        if "verify" in spec:
            load_cell(spec["verify"]["cell"], n_joints=sc.robot.n)
    except ArmtrackError as e:
        assert "\n" not in str(e), str(e)
        return f"run error {type(e).__name__}"
    return "ran"


def _augmented(doc: dict) -> dict:
    """A shipped scenario with every optional field it can take set to a valid value, so the
    mutations also reach the optional fields (rate, model_scale, qd0, window, disturbances, ...)."""
    from armtrack.robot.io import get_model

    d = copy.deepcopy(doc)
    n = get_model(d["robot"]["model"]).n
    dt = d.get("dt", 1e-3)
    d.update({k: v for k, v in (("seed", 0), ("episodes", 1), ("description", "fuzz"), ("dt", dt)) if k not in d})
    d["controller"].setdefault("rate", 0.5 / dt)
    d["controller"].setdefault("model_scale", 1.0)
    d.setdefault("output", {}).setdefault("log_every", 5)
    d.setdefault("metrics", {}).setdefault("window", [0.0, d["duration"]])
    d.setdefault("initial", {}).setdefault("qd0", [0.0] * n)
    pl = d.setdefault("plant", {})
    pl.setdefault("integrator", "rk4")
    if pl.get("type", "rigid_body") == "rigid_body":
        pl.setdefault("friction", True)
        pl.setdefault("saturate", True)
        d["disturbances"] = d.get("disturbances", []) + [
            {"type": "payload_step", "t": 0.001, "mass": 0.1, "com": [0.0, 0.0, 0.01]},
            {"type": "force_step", "t_on": 0.0, "t_off": 1.0, "wrench": [1.0, 0.0, 0.0, 0.0, 0.0, 0.1]},
            {"type": "force_impulse", "t": 0.001, "impulse": [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]},
            {"type": "torque_noise", "std": [0.01] * n, "t_on": 0.0, "t_off": 5.0}]
    else:
        pl.update({k: v for k, v in (("wn", 30.0), ("zeta", 1.0)) if k not in pl})
    if "target" in d:
        d.setdefault("camera", {}).update(baseline=0.2, p_outlier=0.01, quantize=True)
        d.setdefault("estimator", {}).update(extra_delay_s=0.01, robust="student_t")
        d["estimator"].setdefault("options", {})["ess_threshold"] = 0.5
    return d


SCENARIO_DOCS = {**{n: SHIPPED[n] for n in SCENARIOS}, **{f"full_{n}": _augmented(SHIPPED[n]) for n in SCENARIOS}}
SCENARIO_PATHS = {n: list(_doc_paths(d)) for n, d in SCENARIO_DOCS.items()}


@pytest.mark.parametrize("name", list(SCENARIO_DOCS))
def test_augmented_scenarios_are_valid(work, name):
    """The unmutated bases are valid and run, so a refusal below is the mutation's doing."""
    from armtrack.experiments.scenario import load_scenario_dict

    f = work / f"base_{name}"
    f.write_text(_toml_text(SCENARIO_DOCS[name]))
    assert _run_briefly(load_scenario_dict(f)) == "ran"


@pytest.mark.parametrize("name", list(SCENARIO_DOCS))
@settings(max_examples=N_SCENARIO, **FUZZ)
@given(data=st.data())
def test_fuzzed_scenarios(work, name, data):
    from armtrack.experiments.scenario import load_scenario_dict

    spec = _load_mutated(data, SCENARIO_DOCS[name], SCENARIO_PATHS[name], work / f"fuzz_{name}",
                         load_scenario_dict, refused=f"scenario {name}: refused")
    if spec is None:
        return
    STATS[f"scenario {name}: " + _run_briefly(spec)] += 1


#: Values that have crashed a run before (user report), at the fields they were found in.
REPORTED = [
    ("seed002_ct.toml", ("controller", "params", "Kd"), "é‮"),
    ("seed002_ct.toml", ("controller", "params", "Kp"), "xxxx"),
    ("seed002_ct.toml", ("controller", "params", "Kp"), {"a": 1}),
    ("puma560_payload_mismatch.toml", ("controller", "params", "K"), "xxxx"),
    ("seed003_clik.toml", ("controller", "params", "Kp"), {"a": 1}),
    ("seed003_clik.toml", ("verify", "cell"), "x" * 5000),
    ("seed003_clik.toml", ("verify", "cell"), "x" * 5000 + ".toml"),
    ("seed003_clik.toml", ("robot", "model"), "m" * 5000 + ".toml"),
    ("ur5_circle.toml", ("reference", "params", "radius"), 1e308),
    ("ur5_circle.toml", ("initial", "ik_guess"), [1e308] * 6),
    ("aubo_i5_figure8_target.toml", ("target", "params"), {"amplitude": 1e308}),
    ("aubo_i5_figure8_target.toml", ("target", "offset"), [1e308, 0.0, 0.0]),
    ("seed000_cosine_target.toml", ("estimator", "options", "n_samples"), "xxxx"),
    # Found by this fuzzing (exhaustive runs of the mutations over every field):
    ("aubo_i5_figure8_target.toml", ("camera", "fps"), 1e-300),            # OverflowError in the motion model
    ("puma560_payload_mismatch.toml", ("reference", "params", "times", 1), 1e-300),   # spline overflow
    ("seed002_ct.toml", ("robot", "model"), "d/" * 2500 + "m.urdf"),       # OSError: file name too long
    ("seed002_ct.toml", ("robot", "model"), "a\x00b.urdf"),
    ("seed002_ct.toml", ("seed",), 10 ** 400),                            # OverflowError in float()
    ("seed002_ct.toml", ("reference", "params", "center"), [[[1.0]]]),
    ("seed002_ct.toml", ("reference", "params", "radius"), True),
]


@pytest.mark.parametrize("name, path, value", REPORTED)
def test_reported_crashes_are_clear_errors(work, name, path, value):
    from armtrack.experiments.scenario import load_scenario_dict

    f = work / f"reported_{name}"
    text = _write_mutated(f, _mutate(SHIPPED[name], path, ("set", value)))
    with pytest.raises(InputError) as ei:
        load_scenario_dict(f)
    _check_error(ei.value, f, text, toml=True)


def test_numerical_trouble_in_a_valid_run_is_one_line(work):
    """A valid but absurd payload offset (1e9 m): the run stops with a NumericalError on one line
    (the message printed its joint vector over two lines)."""
    from armtrack.errors import NumericalError
    from armtrack.experiments.scenario import load_scenario_dict, simulate_scenario

    name = "full_puma560_payload_mismatch.toml"
    f = work / f"regress_{name}"
    f.write_text(_toml_text(_mutate(SCENARIO_DOCS[name], ("disturbances", 2, "com", 0), ("set", 1e9))))
    spec = load_scenario_dict(f)
    spec["duration"] = 0.01
    with pytest.raises(NumericalError) as ei:
        simulate_scenario(spec)
    assert "\n" not in str(ei.value) and "not positive definite" in str(ei.value)


@pytest.mark.parametrize("value", ["[" * 600 + "1" + "]" * 600, "[" * 5000 + "1" + "]" * 5000,
                                   "[" * 100_000 + "1" + "]" * 100_000, "{a = " * 5000 + "1" + "}" * 5000,
                                   "1" * 5000],     # int() refuses more than 4300 digits (ValueError)
                         ids=["array600", "array5000", "array100000", "table5000", "int5000digits"])
def test_deeply_nested_toml_is_a_clear_error(tmp_path, value):
    from armtrack.experiments.scenario import load_scenario_dict

    f = tmp_path / "deep.toml"
    f.write_text("duration = 1.0\nx = " + value + "\n")
    with pytest.raises(InputError) as ei:
        load_scenario_dict(f)
    _check_error(ei.value, f)


# ------------------------------------------------------------------ sweeps
#: Besides the shipped (grid) sweeps, a random-mode sweep of the same scenario.
SWEEP_DOCS = {**{n: SHIPPED[n] for n in SWEEPS},
              "random_mode": {"scenario": "seed002_ct.toml", "mode": "random", "samples": 3, "sample_seed": 1,
                              "seeds": [0, 1], "random": {"controller.params.Kp": {"low": 10.0, "high": 100.0,
                                                                                   "log": True},
                                                          "disturbances[0].mass": {"low": 0.0, "high": 1.0}}}}
SWEEP_PATHS = {n: list(_doc_paths(d)) for n, d in SWEEP_DOCS.items()}


@pytest.mark.parametrize("name", list(SWEEP_DOCS))
@settings(max_examples=N_SWEEP_FILE, **FUZZ)
@given(data=st.data())
def test_fuzzed_shipped_sweeps(work, name, data):
    from armtrack.experiments.sweep import expand, load_sweep

    spec = _load_mutated(data, SWEEP_DOCS[name], SWEEP_PATHS[name], work / f"fuzz_{name}", load_sweep)
    if spec is None:
        return
    assert expand(spec)


@pytest.mark.parametrize("name, path, value", [
    ("sweep_seed002_gains.toml", ("grid", "controller.params.Kp", 0), datetime.date(2024, 1, 1)),  # TypeError
    ("random_mode", ("random", "controller.params.Kp", "low"), -1e308),    # OverflowError in the sampler
    ("random_mode", ("random", "controller.params.Kp", "log"), "yes"),
    ("random_mode", ("seeds",), [0, 2 ** 64]),
    ("sweep_seed002_gains.toml", ("scenario",), "x" * 5000),               # OSError: file name too long
    ("sweep_seed002_gains.toml", ("scenario",), "a\x00b.toml"),
])
def test_sweep_crashes_found_by_fuzzing(work, name, path, value):
    from armtrack.experiments.sweep import load_sweep

    f = work / f"regress_{name}.toml"
    text = _write_mutated(f, _mutate(SWEEP_DOCS[name], path, ("set", value)))
    with pytest.raises(InputError) as ei:
        load_sweep(f)
    _check_error(ei.value, f, text, toml=True)
    assert ei.value.path.startswith(path[0]), str(ei.value)


# ------------------------------------------------------------------ cells
_values = st.one_of(st.none(), st.booleans(), st.integers(-3, 3), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=4), st.just([]), st.lists(st.floats(allow_nan=True, allow_infinity=True),
                                                               max_size=4),
                    st.dictionaries(st.sampled_from(["xyz", "rpy", "low", "high"]), st.floats(), max_size=2),
                    st.sampled_from([1e308, -1e308, 1e12, LONG, [1e308] * 3, [1e300, 1e300]]))


def _set(d, path, value):
    cur = d
    for k in path[:-1]:
        cur = cur[k]
    if value is None:
        if isinstance(cur, dict):
            cur.pop(path[-1], None)
    else:
        cur[path[-1]] = value


def _cell_paths(d, prefix=()):
    for k, v in d.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _cell_paths(v, prefix + (k,))
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for i, x in enumerate(v):
                yield from _cell_paths(x, prefix + (k, i))


CELL_PATHS = list(_cell_paths(CELL))


@settings(max_examples=N_CELL_DICT, **FUZZ)
@given(path=st.sampled_from(CELL_PATHS), value=_values)
def test_fuzzed_cell_files(path, value):
    from armtrack.verify.cell import cell_from_dict

    d = copy.deepcopy(CELL)
    _set(d, path, value)
    try:
        cell_from_dict(d, file="fuzz_cell.toml", n_joints=3)
    except InputError as e:
        assert "fuzz_cell.toml" in str(e)


_ELBOW_T = np.array([0.0, 0.5, 1.0])
_ELBOW_Q = np.array([[0.0, 0.6, -1.3], [0.1, 0.6, -1.3], [0.2, 0.6, -1.3]])


CELL_FILE_PATHS = {n: list(_doc_paths(SHIPPED[n])) for n in CELLS}


@pytest.mark.parametrize("name", CELLS)
@settings(max_examples=N_CELL_FILE, **FUZZ)
@given(data=st.data())
def test_fuzzed_shipped_cells_load_and_verify(work, name, data):
    """Mutated cell files load (then a 3-sample verification runs in them) or are refused clearly."""
    from armtrack.robot.io import load_zoo
    from armtrack.verify.cell import load_cell
    from armtrack.verify.checks import verify
    from armtrack.verify.trajectory_io import JointTrajectory

    cell = _load_mutated(data, SHIPPED[name], CELL_FILE_PATHS[name], work / f"fuzz_{name}",
                         lambda f: load_cell(f, n_joints=3))
    if cell is None:
        return
    paint = cell.paint is not None and cell.paint.grid[0] * cell.paint.grid[1] <= 240 * 80
    try:
        verify(load_zoo("elbow3"), JointTrajectory(t=_ELBOW_T, q=_ELBOW_Q), cell, paint=paint)
    except ArmtrackError as e:
        assert "\n" not in str(e)


@pytest.mark.parametrize("path, value", [
    (("workpiece", "length"), 1e-300),             # QhullError (a flat pipe sector)
    (("workpiece", "length"), 1e308),              # overflow in the collision broad phase
    (("obstacles", 0, "pose", "xyz", 0), 1e308),   # overflow in the point-segment distance
    (("paint", "standoff"), 1e-300),               # overflow casting the deposition step count
    (("paint", "half_angle_deg"), 1e-300),
    (("robot", "link_radius", 0), 1e-300),
    (("checks", "condition_max"), 10 ** 400),      # OverflowError in float()
])
def test_cell_crashes_found_by_fuzzing(work, path, value):
    from armtrack.verify.cell import load_cell

    f = work / "regress_cell.toml"
    text = _write_mutated(f, _mutate(SHIPPED["seed003_cell.toml"], path, ("set", value)))
    with pytest.raises(InputError) as ei:
        load_cell(f, n_joints=3)
    _check_error(ei.value, f, text, toml=True)
    assert ei.value.path == _toml_path(path), str(ei.value)


def test_thin_pipe_far_from_the_axis_is_verified(tmp_path):
    """Valid but extreme: a 1 um thick, 1 km wide pipe (its convex sectors are nearly flat for Qhull)."""
    from armtrack.robot.io import load_zoo
    from armtrack.verify.cell import cell_from_dict
    from armtrack.verify.checks import verify
    from armtrack.verify.trajectory_io import JointTrajectory

    cell = cell_from_dict({"workpiece": {"shape": "pipe", "radius": 1000.0, "inner_radius": 999.999999,
                                         "length": 1e-6}}, file="thin.toml", n_joints=3)
    v = verify(load_zoo("elbow3"), JointTrajectory(t=_ELBOW_T, q=_ELBOW_Q), cell, paint=False)
    assert len(v.status) == 3


# ------------------------------------------------------------------ robot models (zoo TOML)
ZOO_DOCS = {n: tomllib.loads((ZOO_DIR / n).read_text("utf-8")) for n in ZOO}
ZOO_PATHS = {n: list(_doc_paths(ZOO_DOCS[n])) for n in ZOO}


def _exercise_model(robot):
    """FK, Jacobian and (when the model has them) dynamics at a few configurations: finite or a clear error."""
    from armtrack.robot import dynamics as D
    from armtrack.robot.kinematics import fkine, jacobian

    q = np.stack([np.zeros(robot.n), robot.random_q(np.random.default_rng(0))])
    try:
        assert np.all(np.isfinite(fkine(robot, q)))
        assert np.all(np.isfinite(jacobian(robot, q)))
        if robot.closed_form is not None or robot.has_inertia:
            qd = np.ones_like(q)
            assert np.all(np.isfinite(D.mass_matrix(robot, q)))
            assert np.all(np.isfinite(D.rnea(robot, q, qd, qd)))
    except ArmtrackError:
        pass


@pytest.mark.parametrize("name", ZOO)
@settings(max_examples=N_ZOO, **FUZZ)
@given(data=st.data())
def test_fuzzed_zoo_models(tmp_path_factory, name, data):
    from armtrack.robot.io import get_model

    robot = _load_mutated(data, ZOO_DOCS[name], ZOO_PATHS[name],
                          tmp_path_factory.getbasetemp() / f"fuzz_model_{name}", lambda f: get_model(str(f)))
    if robot is None:
        return
    _exercise_model(robot)


@pytest.mark.parametrize("name, path, value", [
    ("planar2_liu.toml", ("dynamics", "P", 2), 1.3407807929942597e154),   # OverflowError in the P check
    ("planar2_liu.toml", ("dynamics", "P", 3), 1.8343807498595058e307),   # overflow in the gravity torque
    ("ur5.toml", ("links", 0, "d"), 1e308),
    ("ur5.toml", ("links", 1, "mass"), 10 ** 400),
    ("puma560.toml", ("gravity",), [0.0, 0.0, -1e300]),
])
def test_model_crashes_found_by_fuzzing(tmp_path, name, path, value):
    from armtrack.robot.io import load_model

    f = tmp_path / name
    text = _write_mutated(f, _mutate(ZOO_DOCS[name], path, ("set", value)))
    with pytest.raises(InputError) as ei:
        load_model(f)
    _check_error(ei.value, f, text, toml=True)


# ------------------------------------------------------------------ URDF
URDF = """<?xml version="1.0"?>
<robot name="fuzzarm">
  <link name="base"/>
  <link name="l1">
    <inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="2.0"/>
      <inertia ixx="0.02" iyy="0.02" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" effort="50" velocity="2"/>
    <dynamics damping="0.1" friction="0.2"/>
  </joint>
  <link name="l2">
    <inertial><origin xyz="0.2 0 0" rpy="0 0 0"/><mass value="1.0"/>
      <inertia ixx="0.001" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.3" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.0" upper="2.0" effort="30" velocity="3"/>
  </joint>
  <link name="l3">
    <inertial><mass value="0.5"/><inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="j3" type="prismatic">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0.0" upper="0.2" effort="100" velocity="0.5"/>
  </joint>
  <link name="l4"/>
  <joint name="j4" type="continuous">
    <parent link="l3"/><child link="l4"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit effort="10" velocity="5"/>
  </joint>
  <link name="tool"/>
  <joint name="tool_mount" type="fixed">
    <parent link="l4"/><child link="tool"/><origin xyz="0 0 0.1" rpy="0 0 0"/>
  </joint>
</robot>
"""
_URDF_ELEMENTS = len(list(ET.fromstring(URDF).iter()))
_URDF_VALUES = ["", "xxxx", "nan", "inf", "-inf", "1e308", "-1e308", "1e400", "1e12", "-1", "0", "0 0 0", "1 2",
                "1 2 3 4", "nan nan nan", "1e308 1e308 1e308", "1e-320 0 0", "-1e10 0 1e10", LONG, "é‮",
                "revolute", "continuous", "floating", "planar", "fixed", "base", "l1", "tool", "nope", "0x10",
                "1,2,3", "true", " 1  2  3 "]
URDF_MUTATION = st.one_of(
    st.tuples(st.just("attr"), st.integers(0, _URDF_ELEMENTS - 1), st.integers(0, 5),
              st.one_of(st.sampled_from(_URDF_VALUES), st.floats().map(repr), st.text(max_size=5))),
    st.tuples(st.just("delattr"), st.integers(0, _URDF_ELEMENTS - 1), st.integers(0, 5)),
    st.tuples(st.just("delete"), st.integers(1, _URDF_ELEMENTS - 1)),
    st.tuples(st.just("duplicate"), st.integers(1, _URDF_ELEMENTS - 1)),
    st.tuples(st.just("unknown"), st.integers(0, _URDF_ELEMENTS - 1)),
    st.tuples(st.just("deep"), st.integers(0, _URDF_ELEMENTS - 1), st.sampled_from([50, 300, 3000])),
    st.tuples(st.just("truncate"), st.integers(0, len(URDF))),
    st.tuples(st.just("bytes"), st.integers(0, len(URDF)), st.binary(min_size=1, max_size=6)),
)


def _mutated_urdf(mut) -> bytes:
    root = ET.fromstring(URDF)
    elems = list(root.iter())
    parents = {c: p for p in root.iter() for c in p}
    kind = mut[0]
    if kind == "truncate":
        return URDF[:mut[1]].encode()
    if kind == "bytes":
        raw = URDF.encode()
        return raw[:mut[1]] + mut[2] + raw[mut[1]:]
    e = elems[mut[1]]
    if kind in ("attr", "delattr"):
        keys = sorted(e.attrib)
        if not keys:
            e.set("value", mut[3] if kind == "attr" else "")
        elif kind == "attr":
            e.set(keys[mut[2] % len(keys)], mut[3])
        else:
            del e.attrib[keys[mut[2] % len(keys)]]
    elif kind == "delete":
        parents[e].remove(e)
    elif kind == "duplicate":
        parents[e].append(copy.deepcopy(e))
    elif kind == "unknown":
        ET.SubElement(e, "zz_unknown", {"x": "1"})
    elif kind == "deep":
        # Deep nesting inside an element (as text: ElementTree itself would recurse too deeply).
        marker = "zz_deep_marker"
        ET.SubElement(e, marker)
        text = ET.tostring(root, encoding="unicode")
        return text.replace(f"<{marker} />", "<nest>" * mut[2] + "</nest>" * mut[2]).encode()
    return ET.tostring(root, encoding="utf-8")


@settings(max_examples=N_URDF, **FUZZ)
@given(mut=URDF_MUTATION)
def test_fuzzed_urdf_files(tmp_path_factory, mut):
    from armtrack.robot.io import get_model

    f = tmp_path_factory.getbasetemp() / "fuzzarm.urdf"
    f.write_bytes(_mutated_urdf(mut))
    try:
        robot = get_model(str(f))
    except InputError as e:
        _check_error(e, f)
        return
    _exercise_model(robot)


@pytest.mark.parametrize("element, attr, value", [
    (11, 0, "1e308 1e308 1e308"),    # axis xyz: overflow in its norm
    (4, 1, "1e308 0 0"),             # inertial origin xyz
    (13, 0, "xxxx"),                 # dynamics damping (yourdfpy keeps it a string)
    (13, 0, "\x000.1"),
    (12, 0, "1e308"),                # limit effort
    (5, 0, "inf"),                   # mass: NaN from the merged centre of mass
])
def test_urdf_crashes_found_by_fuzzing(tmp_path, element, attr, value):
    from armtrack.robot.io import get_model

    f = tmp_path / "bad.urdf"
    f.write_bytes(_mutated_urdf(("attr", element, attr, value)))
    with pytest.raises(InputError) as ei:
        get_model(str(f))
    _check_error(ei.value, f)
    assert ei.value.path, str(ei.value)


def test_the_fuzzed_urdf_is_valid(tmp_path):
    from armtrack.robot.io import get_model

    (tmp_path / "a.urdf").write_text(URDF)
    r = get_model(str(tmp_path / "a.urdf"))
    assert r.n == 4 and r.has_inertia
    _exercise_model(r)


# ------------------------------------------------------------------ trajectory CSV
_NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                     st.sampled_from(["1e308", "-1e308", "1e400", "1e7", "-1e7", "999999", "1e-300", "5e-324",
                                      "0x1p3", "1_000", " 1.5 ", "nan", "+inf", "1e6"]))


@settings(max_examples=N_CSV, **FUZZ)
@given(text=st.one_of(
    st.text(max_size=200),
    st.lists(st.lists(st.one_of(_NUMBERS, st.text(max_size=3)),
                      min_size=1, max_size=5), max_size=6).map(
        lambda rows: "t,q1,q2,q3\n" + "\n".join(",".join(r) for r in rows))))
def test_fuzzed_trajectory_csv(tmp_path_factory, text):
    from armtrack.robot.io import load_zoo
    from armtrack.verify.trajectory_io import read_trajectory

    f = tmp_path_factory.getbasetemp() / "traj.csv"
    f.write_text(text)
    try:
        tr = read_trajectory(f, load_zoo("elbow3"))
    except InputError as e:
        assert "traj.csv" in str(e)
        return
    assert np.all(np.isfinite(tr.q))


@settings(max_examples=N_CSV_HUGE, **FUZZ)
@given(header=st.sampled_from(["t,q1,q2,q3", "t,q1_deg,q2_deg,q3_deg", "t,x,y,z", "t,x,y,z,roll,pitch,yaw"]),
       rows=st.lists(st.lists(st.one_of(st.floats(-2.0, 2.0).map(repr), _NUMBERS), min_size=7, max_size=7),
                     min_size=2, max_size=4),
       times=st.sampled_from([None, ["0", "1e-300", "2e-300", "3e-300"], ["0", "5e-324", "1e-323", "1.5e-323"],
                              ["-1e6", "0", "1e6", "1e6"], ["0", "1e5", "2e5", "3e5"]]))
def test_fuzzed_trajectory_csv_huge_values_are_refused_or_verified(tmp_path_factory, header, rows, times):
    """Huge joint values (1e308) and absurd sample spacing: an InputError, or a verification
    without overflow warnings (the user's report: +-1e308 flooded the terminal)."""
    from armtrack.robot.io import load_zoo
    from armtrack.verify.checks import verify
    from armtrack.verify.trajectory_io import read_trajectory

    ncol = len(header.split(","))
    lines = [header]
    for i, r in enumerate(rows):
        t = times[i] if times else repr(0.1 * i)
        lines.append(",".join([t] + r[:ncol - 1]))
    f = tmp_path_factory.getbasetemp() / "huge.csv"
    f.write_text("\n".join(lines) + "\n")
    robot = load_zoo("elbow3")
    try:
        tr = read_trajectory(f, robot)
        v = verify(robot, tr, None, paint=False)
    except InputError as e:
        _check_error(e, f)
        return
    assert len(v.status) == tr.T


@pytest.mark.parametrize("value", ["1e308", "-1e308", "1.7976931348623157e308", "1e7"])
def test_joint_values_of_absurd_magnitude_are_refused(tmp_path, value):
    from armtrack.robot.io import load_zoo
    from armtrack.verify.trajectory_io import read_trajectory

    f = tmp_path / "big.csv"
    f.write_text(f"t,q1,q2,q3\n0,0,0,0\n1,{value},0,0\n")
    with pytest.raises(InputError, match=r"big\.csv: line 3: expected a magnitude"):
        read_trajectory(f, load_zoo("elbow3"))


# ------------------------------------------------------------------ sweeps (fields)
@settings(max_examples=N_SWEEP, **FUZZ)
@given(key=st.sampled_from(["scenario", "seeds", "mode", "samples", "sample_seed", "func", "grid", "random", "x"]),
       value=st.one_of(_values, st.dictionaries(st.sampled_from(["controller.params.Kp", "duration", "nope.x",
                                                                  "controller.params.Kd"]),
                                                 st.one_of(st.lists(st.floats(0.1, 100), max_size=3),
                                                           st.lists(st.sampled_from([1e308, "x", {}]), max_size=2),
                                                           st.dictionaries(st.sampled_from(["low", "high", "log"]),
                                                                           st.floats(allow_nan=True), max_size=3)),
                                                 max_size=2)))
def test_fuzzed_sweep_files(tmp_path_factory, key, value):
    from armtrack.experiments.sweep import load_sweep

    tmp_path = tmp_path_factory.getbasetemp()
    base = {"name": "b", "duration": 0.1, "robot": {"model": "planar2"},
            "reference": {"type": "circle", "params": {"center": [1.0, 0.5], "radius": 0.3}},
            "controller": {"type": "pd", "params": {"Kp": [50.0, 50.0]}}}
    (tmp_path / "b.toml").write_text(tomli_w.dumps(base))
    sw = {"scenario": "b.toml", "grid": {"controller.params.Kp": [[10.0, 10.0]]}}
    if value is None:
        sw.pop(key, None)
    else:
        sw[key] = value
    f = tmp_path / "sweep.toml"
    try:
        f.write_text(tomli_w.dumps(sw))
    except (TypeError, ValueError):
        return
    try:
        load_sweep(f)
    except InputError as e:
        assert "sweep.toml" in str(e) or "b.toml" in str(e) or e.path is not None


# ------------------------------------------------------------------ run logs
@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    """A small valid run folder (planar2, 3 logged samples, 2 episodes)."""
    from armtrack.experiments.scenario import simulate_scenario, validate_scenario

    spec = validate_scenario({"name": "r", "duration": 0.02, "episodes": 2, "robot": {"model": "planar2"},
                              "reference": {"type": "circle", "params": {"center": [1.0, 0.5], "radius": 0.3}},
                              "controller": {"type": "pd", "params": {"Kp": [50.0, 50.0]}},
                              "output": {"log_every": 10}})
    d = tmp_path_factory.mktemp("good_run") / "run"
    _, log = simulate_scenario(spec)
    log.save(d)
    return d


def _npz_bytes(arrs: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrs)
    return buf.getvalue()


_JSON_DOCS = ["", "{", "[]", "1", '"x"', "null", '{"format": "armtrack.runlog/2", "meta": {}}',
              '{"format": "armtrack.runlog/1"}', '{"format": "armtrack.runlog/1", "meta": []}',
              '{"format": "armtrack.runlog/1", "meta": {"robot": 5}}', '{"format": 1, "meta": {}}',
              '{"format": "armtrack.runlog/1", "meta": {"robot": "' + LONG + '"}}',
              '{"format": "armtrack.runlog/1", "meta": {"robot": "nope"}}', "[" * 100_000, "\ud800",
              '{"format": "armtrack.runlog/1", "meta": {"n": 1' + "0" * 5000 + "}}"]
_ARRAY_VALUES = [np.zeros(0), np.zeros((0, 2, 2)), np.array(5.0), np.array(["a", "b"]), np.array([True, False]),
                 np.full((3, 2, 2), np.nan), np.full((3, 2, 2), 1e308), np.zeros((3, 2)), np.zeros((3, 2, 3)),
                 np.zeros((4, 2, 2)), np.zeros((3, 1, 2)), np.array([0.0, 0.0, 0.0]), np.array([0.0, -1.0, 1.0]),
                 np.zeros((3, 2, 2), complex), np.zeros((3, 2, 2, 1)), np.arange(3, dtype=np.int64),
                 np.array([0.0, 1.0, np.inf])]


@settings(max_examples=N_RUNLOG, **FUZZ)
@given(data=st.data())
def test_fuzzed_run_logs(tmp_path_factory, good_run, data):
    """Corrupt runlog.json / runlog.npz: RunLog.load, the verifier's reader and the replay either
    work or raise an InputError naming the file."""
    from armtrack.report.commands import load_inputs
    from armtrack.report.replay import build_scene
    from armtrack.sim.runlog import RunLog
    from armtrack.verify.trajectory_io import from_runlog

    d = tmp_path_factory.getbasetemp() / "fuzz_run" / "run"
    if d.parent.exists():
        shutil.rmtree(d.parent)
    shutil.copytree(good_run, d)
    with np.load(good_run / "runlog.npz") as z:
        arrs = {k: z[k] for k in z.files}
    kind = data.draw(st.sampled_from(["json", "json_meta", "npz_raw", "npz_drop", "npz_set", "npz_add"]), label="kind")
    if kind == "json":
        (d / "runlog.json").write_bytes(data.draw(st.one_of(st.sampled_from(_JSON_DOCS).map(
            lambda s: s.encode("utf-8", "surrogatepass")), st.binary(max_size=40)), label="json"))
    elif kind == "json_meta":
        doc = json.loads((d / "runlog.json").read_text())
        key = data.draw(st.sampled_from(sorted(doc["meta"]) + ["robot", "format"]), label="key")
        val = data.draw(st.sampled_from([None, 5, "x", [], {}, LONG, -1, 1e308, True]), label="val")
        if key == "format":
            doc["format"] = val
        elif val is None:
            doc["meta"].pop(key, None)
        else:
            doc["meta"][key] = val
        (d / "runlog.json").write_text(json.dumps(doc))
    elif kind == "npz_raw":
        raw = (d / "runlog.npz").read_bytes()
        cut = data.draw(st.integers(0, len(raw)), label="cut")
        junk = data.draw(st.binary(max_size=8), label="junk")
        (d / "runlog.npz").write_bytes(raw[:cut] + junk)
    elif kind == "npz_drop":
        k = data.draw(st.sampled_from(sorted(arrs)), label="drop")
        del arrs[k]
        (d / "runlog.npz").write_bytes(_npz_bytes(arrs))
    elif kind == "npz_set":
        k = data.draw(st.sampled_from(sorted(arrs)), label="array")
        arrs[k] = data.draw(st.sampled_from(_ARRAY_VALUES), label="value")
        (d / "runlog.npz").write_bytes(_npz_bytes(arrs))
    else:
        k = data.draw(st.sampled_from(["ref.q_d", "extra.zz", "zz", "ref.zz", "extra."]), label="add")
        arrs[k] = data.draw(st.sampled_from(_ARRAY_VALUES), label="value")
        (d / "runlog.npz").write_bytes(_npz_bytes(arrs))
    try:
        log = RunLog.load(d)
    except InputError as e:
        _check_error(e, Path(e.file or d))
        return
    try:
        from_runlog(d)
        log2, robot, _ = load_inputs(d)
        build_scene(log2, robot, max_samples=10)
    except InputError as e:
        _check_error(e, Path(e.file or d))
    assert log.T == len(log.t)


_JSON_OK = '{"format": "armtrack.runlog/1", "meta": {"robot": "planar2"}}'
RUNLOG_CRASHES = [  # (runlog.json text or None, {array: value or None to drop} or raw npz bytes, file, field)
    ("[]", {}, "runlog.json", None),                                    # AttributeError: list has no .get
    ('{"format": "armtrack.runlog/1"}', {}, "runlog.json", "meta"),   # KeyError
    ("[" * 100_000, {}, "runlog.json", None),                           # RecursionError
    ('{"format": "armtrack.runlog/1", "meta": {"n": 1' + "0" * 5000 + "}}", {}, "runlog.json", None),  # ValueError
    (None, b"", "runlog.npz", None),                                    # EOFError
    (None, b"PK\x03\x04junk", "runlog.npz", None),                     # BadZipFile
    (None, b"\x00", "runlog.npz", None),                                # ValueError (pickle)
    (None, {"q": np.array([object()], dtype=object)}, "runlog.npz", None),
    (None, {"t": None}, "runlog.npz", "t"),                             # TypeError: len() of unsized object
    (None, {"q": None}, "runlog.npz", "q"),                             # AttributeError: None.shape
    (None, {"q": np.zeros(0)}, "runlog.npz", "q"),                      # IndexError: tuple index
    (None, {"q": np.zeros((4, 2, 2))}, "runlog.npz", "q"),              # IndexError in the replay
    (None, {"qd": np.zeros(0)}, "runlog.npz", "qd"),
    (None, {"ref.q_d": np.zeros(0)}, "runlog.npz", "ref.q_d"),
    (None, {"q": np.zeros((3, 2, 2), complex)}, "runlog.npz", "q"),
    (None, {"t": np.array(["a", "b", "c"])}, "runlog.npz", "t"),
    (None, {"zz": np.zeros(3)}, "runlog.npz", "zz"),
]


@pytest.mark.parametrize("json_text, arrays, file, field", RUNLOG_CRASHES,
                         ids=[f"{c[2]}-{i}" for i, c in enumerate(RUNLOG_CRASHES)])
def test_run_log_crashes_found_by_fuzzing(good_run, tmp_path, json_text, arrays, file, field):
    from armtrack.sim.runlog import RunLog

    d = tmp_path / "run"
    shutil.copytree(good_run, d)
    if json_text is not None:
        (d / "runlog.json").write_text(json_text)
    if isinstance(arrays, bytes):
        (d / "runlog.npz").write_bytes(arrays)
    elif arrays:
        with np.load(good_run / "runlog.npz") as z:
            arrs = {k: z[k] for k in z.files}
        for k, v in arrays.items():
            if v is None:
                del arrs[k]
            else:
                arrs[k] = v
        (d / "runlog.npz").write_bytes(_npz_bytes(arrs))
    with pytest.raises(InputError) as ei:
        RunLog.load(d)
    _check_error(ei.value, d / file)
    assert Path(ei.value.file).name == file and ei.value.path == field, str(ei.value)


def test_run_log_for_another_robot_is_a_clear_error(good_run, tmp_path):
    """The replay of a 2-joint run with a 3-joint model named the field but not the file."""
    from armtrack.report.commands import load_inputs

    with pytest.raises(InputError) as ei:
        load_inputs(good_run, model="elbow3")
    _check_error(ei.value, good_run / "runlog.npz")
    assert ei.value.path == "q" and "2 joints" in str(ei.value)


# ------------------------------------------------------------------ verification folders (armtrack export)
@pytest.fixture(scope="module")
def good_verified(tmp_path_factory, good_run):
    from armtrack.verify.commands import run_verify

    ROOT_RUN[:] = [good_run]
    d = tmp_path_factory.mktemp("good_verified")
    t = np.linspace(0, 1, 6)
    rows = ["t,q1,q2,q3"] + [f"{float(a)!r},{0.1 * float(a)!r},0.6,-1.3" for a in t]
    (d / "traj.csv").write_text("\n".join(rows) + "\n")
    run_verify(d / "traj.csv", "elbow3", None, d / "v")
    return d / "v"


_JSON_VALUES = [None, True, 0, -1, 1e308, "x", "", LONG, "../../../etc/passwd", "/etc/passwd", [], {}, [1, 2],
                {"a": 1}, "n" * 300 + ".csv", "planar2", "elbow3", 2, 3, 1.5, "\x00"]


def _json_paths(doc, prefix=(), depth=0):
    items = doc.items() if isinstance(doc, dict) else enumerate(doc[:2])
    for k, v in items:
        p = prefix + (k,)
        yield p
        if isinstance(v, (dict, list)) and depth < 2:
            yield from _json_paths(v, p, depth + 1)


def _replay_with(jf: Path):
    """'armtrack view --verification' reads the same file: a replay, or an InputError naming it."""
    from armtrack.report.replay import build_scene
    from armtrack.robot.io import load_zoo
    from armtrack.sim.runlog import RunLog

    log = RunLog.load(ROOT_RUN[0])
    try:
        build_scene(log, load_zoo("planar2"), verification=jf, verification_file=str(jf), max_samples=10)
    except InputError as e:
        _check_error(e, Path(e.file or jf))


ROOT_RUN = []   # the good run folder, set by the good_verified fixture


@settings(max_examples=N_VERIFIED, **FUZZ)
@given(data=st.data())
def test_fuzzed_verification_folders(tmp_path_factory, good_verified, data):
    """Corrupt verification.json fields (or the trajectory it points to): load_verified and
    'armtrack export' either export or refuse with an InputError; never another exception."""
    from click.testing import CliRunner

    from armtrack.export.commands import export_cmd, load_verified

    base = tmp_path_factory.getbasetemp() / "fuzz_verified"
    if base.exists():
        shutil.rmtree(base)
    d = base / "v"
    shutil.copytree(good_verified, d)
    doc = json.loads((d / "verification.json").read_text())
    kind = data.draw(st.sampled_from(["field", "field", "field", "raw", "csv"]), label="kind")
    if kind == "field":
        path = data.draw(st.sampled_from(list(_json_paths(doc))), label="path")
        val = data.draw(st.one_of(st.sampled_from(_JSON_VALUES + ["__delete__"]),
                                  st.floats(allow_nan=True, allow_infinity=True)), label="value")
        cur = doc
        for k in path[:-1]:
            cur = cur[k]
        if val == "__delete__":
            del cur[path[-1]]
        else:
            cur[path[-1]] = val
        (d / "verification.json").write_text(json.dumps(doc))
    elif kind == "raw":
        (d / "verification.json").write_bytes(data.draw(st.one_of(
            st.sampled_from([b"", b"{", b"[]", b"null", b"\xff\xfe", b"[" * 100_000,
                             b'{"samples": 1' + b"0" * 5000 + b"}"]),
            st.binary(max_size=30)),
            label="raw"))
    else:
        # Change the trajectory and make the hash match: the CSV itself is then the bad input.
        text = data.draw(st.sampled_from(["", "t,q1,q2,q3\n", "t,q1,q2\n0,0,0\n1,0,0\n",
                                          "t,q1,q2,q3\n0,1e308,0,0\n1,0,0,0\n",
                                          "t,q1,q2,q3\n0,0,0,0\n0,0,0,0\n", "x\n", "t,q1,q2,q3\n0,0,0,0\n1,nan,0,0\n",
                                          "t,q1,q2,q3,q4\n0,0,0,0,0\n1,0,0,0,0\n"]), label="csv")
        (d / doc["trajectory"]["file"]).write_text(text)
        doc["trajectory"]["sha256"] = hashlib.sha256(text.encode()).hexdigest()
        (d / "verification.json").write_text(json.dumps(doc))
    _replay_with(d / "verification.json")
    try:
        load_verified(d)
    except InputError as e:
        _check_error(e, Path(e.file or d / "verification.json"))
        return
    out = base / "prog.csv"
    r = CliRunner().invoke(export_cmd, [str(d), "-f", "csv", "-o", str(out), "--force", "-q"])
    assert r.exception is None or isinstance(r.exception, (SystemExit, InputError)), repr(r.exception)
    if isinstance(r.exception, InputError):
        _check_error(r.exception, Path(r.exception.file or d / "verification.json"))
    for p in base.rglob("*"):
        assert base in p.parents


@pytest.mark.parametrize("path, value", [
    (("trajectory", "file"), 5),                    # TypeError joining the path
    (("trajectory", "file"), "../../etc/passwd"),   # outside the folder
    (("trajectory",), None),                        # KeyError
    (("robot", "n"), "3"),
    (("feasible",), None),                          # KeyError in export
    (("first_violation",), [1]),
    (("valid_ratio",), math.nan),
    (("per_sample", "status", 0), 9.3e18),          # OverflowError converting the status codes (view)
])
def test_verification_crashes_found_by_fuzzing(tmp_path, good_verified, path, value):
    from armtrack.export.commands import load_verified
    from armtrack.report.replay import load_verification

    d = tmp_path / "v"
    shutil.copytree(good_verified, d)
    doc = json.loads((d / "verification.json").read_text())
    cur = doc
    for k in path[:-1]:
        cur = cur[k]
    if value is None:
        del cur[path[-1]]
    else:
        cur[path[-1]] = value
    (d / "verification.json").write_text(json.dumps(doc))
    reader = load_verification if path[0] == "per_sample" else load_verified
    with pytest.raises(InputError) as ei:
        reader(d / "verification.json" if reader is load_verification else d)
    _check_error(ei.value, d / "verification.json")
    assert ei.value.path.startswith(_toml_path(path[:2] if path[0] != "per_sample" else ("status",))), str(ei.value)


# ------------------------------------------------------------------ end to end through the CLI
def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "armtrack.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=120, cwd=cwd)


def _assert_one_line_error(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("armtrack: error: "), r.stderr[-2000:]
    assert "Warning" not in r.stderr
    for n in needles:
        assert n in lines[0], lines[0]


CLI_RUNS = [
    ("seed002_ct.toml", ("controller", "params", "Kp"), "xxxx", "controller.params.Kp"),
    ("seed003_clik.toml", ("verify", "cell"), "x" * 5000, "verify.cell"),
    ("seed002_ct.toml", ("reference", "params", "radius"), 1e308, "reference.params.radius"),
    ("seed002_ct.toml", ("zz",), "__fuzz_deep_a_100000__", "nested too deeply"),
]


@pytest.mark.parametrize("name, path, value, needle", CLI_RUNS)
def test_cli_run_of_bad_scenarios(work, tmp_path, name, path, value, needle):
    f = work / f"cli_{name}"
    d = copy.deepcopy(SHIPPED[name])
    cur = d
    for k in path[:-1]:
        cur = cur[k]
    cur[path[-1]] = value
    f.write_text(_toml_text(d))
    out = tmp_path / "out"
    r = _cli("run", f, "--out", out, "-q")
    _assert_one_line_error(r, f.name, needle)
    assert not out.exists()


def test_cli_verify_and_export_of_bad_files(tmp_path, good_verified):
    f = tmp_path / "huge.csv"
    f.write_text("t,q1,q2,q3\n0,1e308,0,0\n1,-1e308,0,0\n")
    r = _cli("verify", f, "-m", "elbow3", "-o", tmp_path / "v")
    _assert_one_line_error(r, "huge.csv", "line 2")
    assert not (tmp_path / "v").exists()
    d = tmp_path / "ver"
    shutil.copytree(good_verified, d)
    doc = json.loads((d / "verification.json").read_text())
    doc["trajectory"]["file"] = 5
    (d / "verification.json").write_text(json.dumps(doc))
    r = _cli("export", d, "-f", "urscript", "-o", tmp_path / "p.script")
    _assert_one_line_error(r, "verification.json", "trajectory.file")
    assert not (tmp_path / "p.script").exists()


# ------------------------------------------------------------------ bookkeeping
def test_every_shipped_file_is_fuzzed():
    assert SCENARIOS and SWEEPS and CELLS and ZOO
    assert set(SCENARIOS) | set(SWEEPS) | set(CELLS) == set(SHIPPED)


def test_fuzz_budget():
    """At least 1,000 generated bad files in total (hypothesis examples x parametrized cases)."""
    total = (N_SCENARIO * len(SCENARIO_DOCS) + N_SWEEP_FILE * len(SWEEP_DOCS) + N_CELL_FILE * len(CELLS)
             + N_CELL_DICT + N_ZOO * len(ZOO) + N_URDF + N_CSV + N_CSV_HUGE + N_SWEEP + N_RUNLOG + N_VERIFIED)
    assert total >= 1000, total


# ------------------------------------------------------------------ output confinement
def test_names_in_files_never_write_outside_the_output_folder(tmp_path):
    from armtrack.experiments.scenario import run_scenario
    from armtrack.experiments.sweep import load_sweep, run_sweep
    from armtrack.experiments.sweep_report import write_sweep_report

    sc = {"name": "../../escape", "duration": 0.1, "robot": {"model": "planar2"},
          "reference": {"type": "circle", "params": {"center": [1.0, 0.5], "radius": 0.3}},
          "controller": {"type": "pd", "params": {"Kp": [50.0, 50.0]}}, "output": {"log_every": 20}}
    work = tmp_path / "work"
    work.mkdir()
    (work / "s.toml").write_text(tomli_w.dumps(sc))
    (work / "sw.toml").write_text(tomli_w.dumps({"scenario": "s.toml",
                                                 "grid": {"controller.params.Kp": [[10.0, 10.0], [20.0, 20.0]]}}))
    before = set(tmp_path.rglob("*"))
    run_scenario(work / "s.toml", work / "out")
    spec = load_sweep(work / "sw.toml")
    rows = run_sweep(spec, work / "sweep")
    write_sweep_report(work / "sweep", spec, rows)
    new = set(tmp_path.rglob("*")) - before
    outside = [p for p in new if not (str(p).startswith(str(work / "out")) or str(p).startswith(str(work / "sweep")))]
    assert not outside, outside


def test_safe_join_refuses_escapes(tmp_path):
    from armtrack.fileio import safe_join

    assert safe_join(tmp_path, "a/b.txt") == (tmp_path / "a" / "b.txt").resolve()
    for bad in ("../x", "/etc/passwd", "a/../../x"):
        with pytest.raises(InputError, match="leaves the output directory"):
            safe_join(tmp_path, bad)
