"""Sweep files: what a sweep runs, and which of its runs share a batched simulation.

A sweep file (see :mod:`armtrack.experiments.sweep` for the whole format)
names a base scenario, seeds, and a grid or random distributions over dotted
TOML paths into it (``"controller.params.Kp"``, ``"disturbances[0].mass"``).
:func:`load_sweep` checks it and every resolved scenario before anything
runs; :func:`expand` gives its runs (:class:`RunSpec`: overrides + seed, id a
hash of both) in a fixed order; :func:`_groups` cuts them into chunks whose
runs differ only in batchable overrides
(:func:`armtrack.experiments.build.batchable`) and seed, and
:func:`auto_batch` sizes the chunks.
"""

from __future__ import annotations

import copy
import hashlib
import importlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from armtrack.errors import InputError
from armtrack.experiments.build import batchable
from armtrack.experiments.metrics import run_metrics
from armtrack.experiments.schema import MAX_ABS, load_scenario_dict, validate_scenario
from armtrack.fileio import read_toml

__all__ = ["SweepSpec", "RunSpec", "load_sweep", "expand", "set_path", "get_path", "DEFAULT_FUNC", "resolve_func",
           "batches", "auto_batch", "MAX_AUTO_BATCH"]

#: The sweep function of a file without ``func``: simulate the run, return its metrics.
DEFAULT_FUNC = "armtrack.experiments.metrics:run_metrics"
_PATH_RE = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


def _split_path(path: str):
    """'a.b[2].c' -> ['a', 'b', 2, 'c']."""
    out = []
    for part in path.split("."):
        m = _PATH_RE.fullmatch(part)
        if not m:
            raise InputError(f"bad parameter path {path!r} (expected dotted keys with optional [index])",
                             path=path)
        out.append(m.group(1))
        out.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return out


def get_path(d, path: str):
    cur = d
    for k in _split_path(path):
        try:
            cur = cur[k]
        except (KeyError, IndexError, TypeError):
            raise InputError(f"no such field {path!r} in the scenario", path=path) from None
    return cur


def set_path(d, path: str, value):
    """Set a dotted path in nested dicts/lists; the parent must exist."""
    keys = _split_path(path)
    cur = d
    for k in keys[:-1]:
        try:
            cur = cur[k]
        except (KeyError, IndexError, TypeError):
            raise InputError(f"no such field {path!r} in the scenario", path=path) from None
    last = keys[-1]
    if isinstance(cur, list):
        if not (0 <= last < len(cur)):
            raise InputError(f"index out of range in {path!r}", path=path)
    elif not isinstance(cur, dict):
        raise InputError(f"cannot set {path!r}: parent is not a table", path=path)
    cur[last] = value


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: overrides of the base scenario plus a seed."""

    id: str
    overrides: dict
    seed: int

    def scenario(self, base: dict) -> dict:
        sc = copy.deepcopy(base)
        for p, v in self.overrides.items():
            set_path(sc, p, v)
        sc["seed"] = self.seed
        return sc


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep (see the module docstring for the file format)."""

    base: dict
    grid: dict = field(default_factory=dict)
    random: dict = field(default_factory=dict)
    mode: str = "grid"
    samples: int = 0
    sample_seed: int = 0
    seeds: tuple = (0,)
    func: str = DEFAULT_FUNC
    source: str = ""


def _run_id(overrides: dict, seed: int) -> str:
    blob = json.dumps({"o": overrides, "s": seed}, sort_keys=True, default=float)
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


def expand(spec: SweepSpec) -> list[RunSpec]:
    """Every run of the sweep, in a fixed order (points x seeds)."""
    points: list[dict] = []
    if spec.mode == "grid":
        keys = list(spec.grid)
        for combo in itertools.product(*(spec.grid[k] for k in keys)):
            points.append(dict(zip(keys, combo)))
        if not keys:
            points = [{}]
    else:
        rng = np.random.default_rng(spec.sample_seed)
        for _ in range(spec.samples):
            pt = {}
            for k, dist in spec.random.items():
                lo, hi = dist["low"], dist["high"]
                if dist.get("log", False):
                    v = float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
                else:
                    v = float(rng.uniform(lo, hi))
                pt[k] = v
            points.append(pt)
    runs = []
    for pt in points:
        for s in spec.seeds:
            runs.append(RunSpec(_run_id(pt, int(s)), pt, int(s)))
    return runs


def load_sweep(path) -> SweepSpec:
    """Read and validate a sweep file; errors name the file and the field."""
    path = Path(path)
    f = str(path)
    d = read_toml(path)
    allowed = {"scenario", "seeds", "mode", "samples", "sample_seed", "func", "grid", "random"}
    for k in d:
        if k not in allowed:
            raise InputError(f"unknown key (expected one of: {', '.join(sorted(allowed))})", file=f, path=k)
    if "scenario" not in d:
        raise InputError("missing required field", file=f, path="scenario")
    if not isinstance(d["scenario"], str) or not d["scenario"].strip():
        raise InputError("expected the path of a scenario file", file=f, path="scenario")
    from armtrack.errors import _short
    from armtrack.fileio import path_kind
    try:
        kind = path_kind(path.parent / d["scenario"])
        sc_path = (path.parent / d["scenario"]).resolve()
    except InputError as e:
        raise InputError(e.detail, file=f, path="scenario") from None
    except (OSError, ValueError) as e:
        raise InputError(f"invalid path: {e}", file=f, path="scenario") from None
    if kind != "file":
        raise InputError(f"scenario file {_short(repr(d['scenario']), 120)} not found (relative to the sweep file)",
                         file=f, path="scenario")
    base = load_scenario_dict(sc_path)
    seeds = d.get("seeds", 1)
    if isinstance(seeds, bool) or not isinstance(seeds, (int, list)):
        raise InputError("expected a count or a list of integer seeds", file=f, path="seeds")
    if isinstance(seeds, int):
        if seeds < 1 or seeds > 100_000:
            raise InputError(f"expected 1 <= seeds <= 100000, got {seeds}", file=f, path="seeds")
        seeds = tuple(range(seeds))
    else:
        if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= 2**63 - 1
                                for s in seeds):
            raise InputError("expected a non-empty list of integers in 0 .. 2**63 - 1", file=f, path="seeds")
        seeds = tuple(seeds)
    mode = d.get("mode", "grid")
    if mode not in ("grid", "random"):
        raise InputError(f"expected 'grid' or 'random', got {mode!r}", file=f, path="mode")
    grid = d.get("grid", {})
    rnd = d.get("random", {})
    if not isinstance(grid, dict):
        raise InputError("expected a table", file=f, path="grid")
    if not isinstance(rnd, dict):
        raise InputError("expected a table", file=f, path="random")
    for k, vals in grid.items():
        if not isinstance(vals, list) or not vals:
            raise InputError("expected a non-empty array of values", file=f, path=f"grid.{k}")
        try:
            get_path(base, k)
        except InputError:
            raise InputError(f"no such field in scenario {d['scenario']}", file=f, path=f"grid.{k}") from None
        for i, v in enumerate(vals):
            _check_value(v, f, f"grid.{k}[{i}]")
    for k, dist in rnd.items():
        p = f"random.{k}"
        if not isinstance(dist, dict):
            raise InputError("expected a table {low, high, log}", file=f, path=p)
        for kk in dist:
            if kk not in ("low", "high", "log"):
                raise InputError("unknown key (expected low, high, log)", file=f, path=f"{p}.{kk}")
        for kk in ("low", "high"):
            v = dist.get(kk)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not -MAX_ABS <= v <= MAX_ABS:
                raise InputError(f"expected a finite number of magnitude <= {MAX_ABS:g}", file=f, path=f"{p}.{kk}")
        if "log" in dist and not isinstance(dist["log"], bool):
            raise InputError("expected true or false", file=f, path=f"{p}.log")
        if not dist["low"] < dist["high"]:
            raise InputError("expected low < high", file=f, path=p)
        if dist.get("log", False) and dist["low"] <= 0:
            raise InputError("log sampling needs low > 0", file=f, path=p)
        try:
            get_path(base, k)
        except InputError:
            raise InputError(f"no such field in scenario {d['scenario']}", file=f, path=p) from None
    samples = d.get("samples", 0)
    if mode == "random":
        if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= 100_000:
            raise InputError("expected an integer 1 <= samples <= 100000", file=f, path="samples")
        if not rnd:
            raise InputError("random mode needs a [random] table", file=f, path="random")
    sample_seed = d.get("sample_seed", 0)
    if isinstance(sample_seed, bool) or not isinstance(sample_seed, int) or sample_seed < 0:
        raise InputError("expected an integer >= 0", file=f, path="sample_seed")
    func = d.get("func", DEFAULT_FUNC)
    if not isinstance(func, str) or ":" not in func:
        raise InputError("expected 'module:function'", file=f, path="func")
    spec = SweepSpec(base=base, grid=grid, random=rnd, mode=mode, samples=samples, sample_seed=sample_seed,
                     seeds=seeds, func=func, source=f)
    # Validate every resolved scenario before anything runs (nothing half-done).
    for rs in expand(spec)[: max(1, len(spec.seeds))] if mode == "random" else _one_per_point(spec):
        try:
            validate_scenario(rs.scenario(base), file=str(sc_path))
        except InputError as e:
            raise InputError(f"with {rs.overrides}: {e.detail}", file=f, path=e.path) from None
    return spec


def _one_per_point(spec):
    seen, out = set(), []
    for rs in expand(spec):
        key = json.dumps(rs.overrides, sort_keys=True, default=float)
        if key not in seen:
            seen.add(key)
            out.append(rs)
    return out


def _check_value(v, f, p):
    if isinstance(v, float) and not math.isfinite(v):
        raise InputError("expected a finite number", file=f, path=p)
    if isinstance(v, list):
        for i, x in enumerate(v):
            _check_value(x, f, f"{p}[{i}]")
    elif isinstance(v, dict):
        for k, x in v.items():
            _check_value(x, f, f"{p}.{k}")
    elif not isinstance(v, (bool, int, float, str)):
        # TOML dates and times: no scenario field takes one.
        raise InputError(f"expected a number, string, boolean, array or table, got a {type(v).__name__}",
                         file=f, path=p)


# ------------------------------------------------------------------ chunks
def resolve_func(func: str):
    """The sweep function named ``"module:function"``."""
    mod, _, name = func.partition(":")
    try:
        return getattr(importlib.import_module(mod), name)
    except (ImportError, AttributeError) as e:
        raise InputError(f"cannot import sweep function {func!r}: {e}", path="func") from None


def batches(spec: SweepSpec) -> bool:
    """Whether the sweep's runs may be batched: its function is the metrics of a simulation
    (:func:`armtrack.experiments.metrics.run_metrics`, under any name that resolves to it)."""
    if spec.func == DEFAULT_FUNC:
        return True
    try:
        return resolve_func(spec.func) is run_metrics
    except InputError:
        return False


def _groups(spec: SweepSpec, todo: list, size: int):
    """Chunks of runs that may share one batched simulation (same model and setup)."""
    if size <= 1 or not batches(spec):
        return [[r] for r in todo]
    by: dict = {}
    for r in todo:
        sc = r.scenario(spec.base)
        fixed = {p: v for p, v in r.overrides.items() if not batchable(sc, p, v)}
        by.setdefault(json.dumps(fixed, sort_keys=True, default=float), []).append(r)
    out = []
    for rs in by.values():
        # As few chunks as ``size`` allows, of equal size (+-1): 200 runs in chunks of
        # at most 64 are 4 x 50, not 64 + 64 + 64 + 8.
        k = math.ceil(len(rs) / size)
        bounds = [round(i * len(rs) / k) for i in range(k + 1)]
        out.extend(rs[a:b] for a, b in zip(bounds, bounds[1:]))
    return out


#: Automatic batches: at most this many runs per chunk (bounds what a kill or
#: a failed batch loses, and how long the progress bar waits), and at most
#: ``AUTO_BATCH_BYTES`` of logs, at ``_LOG_BYTES`` per logged sample and episode
#: (measured about 250 B for the planar 2-link arm; 1 KiB leaves room for
#: six or seven joints with an estimator).
MAX_AUTO_BATCH = 256
AUTO_BATCH_BYTES = 512 * 2**20
_LOG_BYTES = 1024


def auto_batch(spec: SweepSpec, todo: list, slots: int) -> int:
    """Runs per chunk when none is given: one chunk per worker slot, memory permitting.

    A batched chunk costs a fixed Python overhead per time step plus a little
    per episode (seed-002 scenario, 10 s at 1 kHz, one worker: 3.1 s for one
    run, 3.7 s for 25, 4.4 s for 100, 6.1 s for 200; BENCHMARKS.md), so few
    large chunks are fastest; one per slot keeps every worker busy.
    """
    if not todo:
        return 1
    samples = 1.0
    for r in todo:
        o = r.overrides
        dur = float(o.get("duration", spec.base["duration"]))
        dt = float(o.get("dt", spec.base["dt"]))
        every = int(o.get("output.log_every", spec.base["output"]["log_every"]))
        samples = max(samples, dur / dt / max(1, every) + 1)
    cap = max(1, min(MAX_AUTO_BATCH, int(AUTO_BATCH_BYTES // (samples * _LOG_BYTES))))
    return min(cap, math.ceil(len(todo) / max(1, slots)))
