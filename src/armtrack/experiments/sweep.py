"""Parameter sweeps and Monte Carlo: local processes or a Dask cluster, with
an SQLite run registry that makes every sweep resumable.

A sweep file::

    scenario = "seed002.toml"           # the base scenario, relative to this file
    seeds = 5                           # every point runs with seeds 0..4 (or a list)
    mode = "grid"                       # "grid" (Cartesian product) or "random"
    samples = 20                        # random mode: number of points
    sample_seed = 0                     # random mode: the sampler's seed
    func = "armtrack.experiments.scenario:run_metrics"   # optional

    [grid]                              # dotted TOML paths into the scenario
    "controller.params.Kp" = [20.0, 30.0, 40.0]
    "disturbances[0].mass" = [0.0, 0.5]

    [random]                            # random mode: one distribution per path
    "controller.params.Kd" = { low = 5.0, high = 50.0, log = true }

Each run is one resolved scenario (the base with the point's overrides and a
seed).  Its id is a hash of (overrides, seed), so the same sweep always
produces the same ids.  Results go to ``registry.sqlite`` in the sweep folder
as each run finishes, one committed transaction per run, written only by the
coordinating process: a sweep killed at any moment and restarted with
``resume=True`` skips the finished runs and loses or duplicates none.
"""

from __future__ import annotations

import copy
import hashlib
import importlib
import itertools
import json
import math
import re
import sqlite3
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from armtrack.errors import ArmtrackError, InputError, NumericalError
from armtrack.fileio import atomic_write_text, read_toml

__all__ = ["SweepSpec", "RunSpec", "load_sweep", "expand", "run_sweep", "start_engine", "Engine", "Registry", "set_path", "get_path"]

DEFAULT_FUNC = "armtrack.experiments.scenario:run_metrics"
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
    from armtrack.experiments.scenario import MAX_ABS, load_scenario_dict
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
    from armtrack.experiments.scenario import validate_scenario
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


# ------------------------------------------------------------------ registry
class Registry:
    """SQLite registry of a sweep's runs (one row per run id)."""

    SCHEMA = """CREATE TABLE IF NOT EXISTS runs (
        id TEXT PRIMARY KEY, overrides TEXT NOT NULL, seed INTEGER NOT NULL,
        status TEXT NOT NULL, metrics TEXT, error TEXT, seconds REAL, finished REAL)"""

    def __init__(self, path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.con = sqlite3.connect(str(self.path), timeout=30)
        self.con.execute("PRAGMA journal_mode=WAL")
        self.con.execute("PRAGMA synchronous=FULL")
        self.con.execute(self.SCHEMA)
        self.con.commit()

    def done_ids(self) -> set:
        return {r[0] for r in self.con.execute("SELECT id FROM runs WHERE status IN ('done', 'failed')")}

    def record(self, rs: RunSpec, status: str, metrics: dict | None, error: str | None, seconds: float):
        with self.con:
            self.con.execute(
                "INSERT OR REPLACE INTO runs (id, overrides, seed, status, metrics, error, seconds, finished) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (rs.id, json.dumps(rs.overrides, sort_keys=True, default=float), rs.seed, status,
                 None if metrics is None else json.dumps(metrics, default=float), error, seconds, time.time()))

    def rows(self) -> list[dict]:
        cur = self.con.execute("SELECT id, overrides, seed, status, metrics, error, seconds FROM runs ORDER BY id")
        out = []
        for i, o, s, st, m, e, sec in cur:
            out.append({"id": i, "overrides": json.loads(o), "seed": s, "status": st,
                        "metrics": json.loads(m) if m else None, "error": e, "seconds": sec})
        return out

    def close(self):
        self.con.close()


# ------------------------------------------------------------------ engines
def _resolve(func: str):
    mod, _, name = func.partition(":")
    try:
        return getattr(importlib.import_module(mod), name)
    except (ImportError, AttributeError) as e:
        raise InputError(f"cannot import sweep function {func!r}: {e}", path="func") from None


def execute_run(func: str, scenario: dict, run_id: str):
    """Run one scenario; an armtrack error is a *result* (status "failed"), not a crash."""
    t0 = time.perf_counter()
    try:
        metrics = _resolve(func)(scenario)
        return run_id, "done", metrics, None, time.perf_counter() - t0
    except ArmtrackError as e:
        return run_id, "failed", None, f"{type(e).__name__}: {e}", time.perf_counter() - t0
    except Exception as e:  # a bug: keep the traceback in the registry, don't lose the sweep
        return run_id, "failed", None, "".join(traceback.format_exception_only(type(e), e)).strip(), \
            time.perf_counter() - t0


def execute_batch(scenarios: list, overrides: list, run_ids: list, progress=None):
    """Run a group of runs that differ only in batchable overrides as one batched simulation.

    An episode that diverges stops the batched simulation (with its index);
    it is then run alone, so its result and error are a single run's, and the
    batch goes on without it.  Any other failure of the batch (e.g. a
    controller parameter that cannot take per-episode values) falls back to
    one run at a time, so a batch never hides a result.  ``progress(runs)``,
    if given, is told how many of the group's runs are done (a float).
    """
    from armtrack.experiments.scenario import run_metrics_batch

    live, out = list(range(len(run_ids))), {}
    while live:
        t0 = time.perf_counter()
        cb = None if progress is None else (lambda f, a=len(out), m=len(live): progress(a + f * m))
        try:
            mets = run_metrics_batch([scenarios[i] for i in live], [overrides[i] for i in live], progress=cb)
        except NumericalError as e:
            b = e.state.get("episode") if isinstance(e.state, dict) else None
            if not isinstance(b, int) or not 0 <= b < len(live) or len(live) == 1:
                break
            i = live.pop(b)
            out[i] = execute_run(DEFAULT_FUNC, scenarios[i], run_ids[i])
            continue
        except Exception:
            break
        dt = (time.perf_counter() - t0) / len(live)
        out.update((i, (run_ids[i], "done", m, None, dt)) for i, m in zip(live, mets))
        live = []
    for i in live:                       # the batch failed for another reason: one at a time
        out[i] = execute_run(DEFAULT_FUNC, scenarios[i], run_ids[i])
    return [out[i] for i in range(len(run_ids))]


def _groups(spec: SweepSpec, todo: list, size: int):
    """Chunks of runs that may share one batched simulation (same model and setup)."""
    from armtrack.experiments.scenario import _batchable

    if spec.func != DEFAULT_FUNC or size <= 1:
        return [[r] for r in todo]
    by: dict = {}
    for r in todo:
        fixed = {p: v for p, v in r.overrides.items() if not _batchable(p, v)}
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


def _exec_group(spec: SweepSpec, group: list, progress=None):
    """Run one chunk; ``progress(runs)`` is told how many of its runs are done."""
    # One thread per worker in every engine (a Dask worker does not limit Numba).
    with _single_thread():
        if len(group) == 1 or spec.func != DEFAULT_FUNC:
            out = []
            for r in group:
                out.append(execute_run(spec.func, r.scenario(spec.base), r.id))
                if progress is not None:
                    progress(len(out))
            return out
        return execute_batch([r.scenario(spec.base) for r in group], [
            {p: v for p, v in r.overrides.items()} for r in group], [r.id for r in group], progress)


#: In a local worker process: (shared array, this worker's slot) where it posts
#: how many runs of its current chunk are done, for the parent's progress bar.
_SLOT = None


def _exec_in_worker(spec: SweepSpec, group: list):
    if _SLOT is None:
        return _exec_group(spec, group)
    arr, i = _SLOT

    def report(x):
        arr[i] = x

    try:
        return _exec_group(spec, group, report)
    finally:
        arr[i] = 0.0            # before the result is sent: the parent never counts a chunk twice


def run_sweep(spec: SweepSpec, out_dir, *, workers: int = 1, scheduler: str | None = None,
              resume: bool = False, progress=None, cluster=None, batch: int = 0,
              engine: "Engine | None" = None) -> list[dict]:
    """Run (or resume) a sweep and return the registry rows.

    Parameters
    ----------
    workers : int
        Local worker processes (1 = run in this process).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a Dask distributed scheduler.
    cluster : optional
        An existing ``dask.distributed`` cluster or Client to use instead.
    engine : Engine, optional
        Workers started beforehand with :func:`start_engine` (then
        ``workers``, ``scheduler`` and ``cluster`` are ignored, and the engine
        stays open for the caller to close).
    resume : bool
        Skip runs the registry already holds; without it an existing
        registry is an error (nothing is overwritten silently).
    progress : callable(done, total, text), optional
    batch : int
        Up to this many runs that differ only in controller gains, payload
        masses, torque-noise levels, wrenches and seed
        are simulated together as one batched simulation (0 = automatic:
        one chunk per worker, see :func:`auto_batch`; 1 = never batch).
        Batched results equal single runs.
    """
    out = Path(out_dir)
    reg_path = out / "registry.sqlite"
    if reg_path.exists() and not resume:
        raise InputError(f"{reg_path} exists: pass --resume to continue that sweep or choose another --out",
                         path="out")
    own = engine is None
    if own:
        engine = start_engine(workers=workers, scheduler=scheduler, cluster=cluster)
    try:
        engine.check()                 # before anything is written
        out.mkdir(parents=True, exist_ok=True)
        reg = Registry(reg_path)
        try:
            atomic_write_text(out / "sweep.json", json.dumps(
                {"source": spec.source, "mode": spec.mode, "grid": spec.grid, "random": spec.random,
                 "samples": spec.samples, "sample_seed": spec.sample_seed, "seeds": list(spec.seeds),
                 "func": spec.func, "base": spec.base}, indent=2, default=float))
            runs = expand(spec)
            done = reg.done_ids()
            todo = [r for r in runs if r.id not in done]
            total, finished = len(runs), len(runs) - len(todo)
            by_id = {r.id: r for r in todo}
            shown = float(finished)

            def _show(running=0.0):
                # Finished runs plus what the chunks in flight report; never backwards.
                nonlocal shown
                if progress:
                    shown = max(shown, finished + running)
                    progress(shown, total, f"{finished}/{total} runs")

            _show()

            def _store_all(results):
                nonlocal finished
                for rid, status, metrics, err, sec in results:
                    reg.record(by_id[rid], status, metrics, err, sec)
                    finished += 1
                    _show()

            n_par = engine.slots
            size = batch if batch > 0 else auto_batch(spec, todo, n_par)
            engine.run(spec, _groups(spec, todo, size), _store_all, _show if progress else None)
            rows = reg.rows()
        finally:
            reg.close()
    finally:
        if own:
            engine.close()
    write_table(out, rows)
    return rows


class _single_thread:
    """Limit BLAS and Numba to one thread in this process for the duration."""

    def __enter__(self):
        self._ctx = None
        try:
            from threadpoolctl import threadpool_limits
            self._ctx = threadpool_limits(1)
        except ImportError:
            pass
        try:
            import numba
            self._nb = numba.get_num_threads()
            numba.set_num_threads(1)
        except Exception:
            self._nb = None
        return self

    def __exit__(self, *exc):
        if self._ctx is not None:
            self._ctx.restore_original_limits()
        if self._nb is not None:
            import numba
            numba.set_num_threads(self._nb)
        return False


_SINGLE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                  "NUMBA_NUM_THREADS": "1"}


def _worker_init(slots=None, counter=None):
    import os
    os.environ.update(_SINGLE_THREAD)
    ctx = _single_thread()
    ctx.__enter__()          # for the worker's whole life
    globals()["_WORKER_LIMITS"] = ctx
    if slots is not None:
        with counter.get_lock():
            i = counter.value
            counter.value += 1
        globals()["_SLOT"] = (slots, i) if i < len(slots) else None


#: Imported once by the fork server (imports only: nothing here starts a thread),
#: and by every Dask worker when a sweep connects.
_PRELOAD = ("numpy", "scipy.linalg", "numba", "threadpoolctl", "armtrack.experiments.sweep",
            "armtrack.experiments.scenario", "armtrack.sim", "armtrack.sim._numba",
            "armtrack.control", "armtrack.robot.dynamics", "armtrack.robot.ik",
            "armtrack.trajectory")


def _preload(modules=_PRELOAD) -> dict:
    """Import the modules every sweep run needs (run on a Dask worker); say what ran."""
    import os

    import armtrack

    for m in modules:
        importlib.import_module(m)
    return {"pid": os.getpid(), "version": armtrack.__version__}


def _profiler_enabled() -> bool:
    from armtrack._optional import require
    dask = require("dask", "sweeps on a Dask cluster")
    return bool(dask.config.get("distributed.worker.profile.enabled", True))


class Engine:
    """Where a sweep's runs execute: this process, local worker processes, or a Dask cluster.

    Created (as :func:`start_engine`), it starts the workers at once: they start up
    (imports: about a second) while this process goes on reading and checking the
    sweep, instead of after it.  ``armtrack sweep`` starts it before it loads the
    sweep file.  Use as a context manager, or call ``close()``.
    """

    def __init__(self, workers: int = 1, scheduler: str | None = None, cluster=None,
                 connect_timeout: float = 20.0):
        self.kind = "dask" if (scheduler or cluster is not None) else ("local" if workers > 1 else "inline")
        self.workers = max(1, int(workers))
        self._ex = self._client = None
        self._own_client = False
        self._warm: list = []
        if self.kind == "local":
            self._start_processes()
        elif self.kind == "dask":
            self._connect(scheduler, cluster, connect_timeout)

    # -- lifecycle
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self):
        if self._ex is not None:
            self._ex.shutdown(wait=True, cancel_futures=True)
            self._ex = None
        if self._client is not None:
            self._warm = []
            if self._own_client:
                self._client.close()
            self._client = None

    def check(self):
        """Raise InputError if the workers cannot run this armtrack's sweeps (Dask only)."""
        if self.kind == "dask":
            self._check_workers()

    def advice(self) -> str | None:
        """A hint when the cluster's settings are known to slow sweeps down (else None)."""
        if self.kind != "dask":
            return None
        try:
            prof = self._client.run(_profiler_enabled)
        except Exception:
            return None
        on = sorted(a for a, v in prof.items() if v)
        if not on:
            return None
        return (f"{len(on)} of {len(prof)} Dask workers run the statistical profiler, which costs GIL-bound "
                "sweep runs 5-20 % (measured on the seed-002 sweep); start workers with "
                "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False (see "
                "armtrack.experiments.sweep.DASK_WORKER_CONFIG)")

    @property
    def slots(self) -> int:
        """How many runs can execute at once (sizes the automatic batches)."""
        if self.kind == "inline":
            return 1
        if self.kind == "local":
            return self.workers
        try:
            n = sum(w.get("nthreads", 1) for w in self._client.scheduler_info()["workers"].values())
        except Exception:
            n = 0
        return max(2, n)

    def run(self, spec, groups, store, running=None):
        """Execute the groups; ``store(results)`` is called here, in order of completion.

        ``running(runs)``, if given, is told how many runs of the chunks in
        flight are done (this process and local workers; Dask reports whole chunks).
        """
        if self.kind == "inline":
            # One worker = one thread, as in the process pool and on Dask.
            with _single_thread():
                for g in groups:
                    store(_exec_group(spec, g, running))
        elif self.kind == "local":
            self._run_processes(spec, groups, store, running)
        else:
            self._run_dask(spec, groups, store)

    # -- local processes
    def _start_processes(self):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        try:
            # A fork server is a clean single-threaded process (forking it is safe, unlike
            # forking this one, which may run threads: progress bars, Numba, Dask) with
            # the heavy modules already imported, so a worker starts in tens of ms
            # instead of importing NumPy, SciPy, Numba and armtrack again (spawn; measured
            # 0.3-0.6 s less per 2-worker sweep).  It is started here, so that it imports
            # while the caller reads the sweep (ensure_running does not wait for it).
            ctx = mp.get_context("forkserver")
            ctx.set_forkserver_preload(list(_PRELOAD))
            from multiprocessing import forkserver
            forkserver.ensure_running()
        except ValueError:                       # no fork server on this platform
            ctx = mp.get_context("spawn")
        # One thread per worker: the workers are the parallelism, and threaded BLAS
        # or Numba pools in every worker would oversubscribe the cores (small
        # matrix products were measured 10-20x slower that way).  The pool starts
        # its processes lazily, so the limits are applied by an initializer in
        # each worker rather than through the parent's environment.
        # Each worker posts its chunk's progress in its own slot of a shared array.
        self._slots = ctx.Array("d", self.workers, lock=False)
        self._ex = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=_worker_init,
                                       initargs=(self._slots, ctx.Value("i", 0)))

    def _run_processes(self, spec, groups, store, running=None):
        from concurrent.futures import FIRST_COMPLETED, wait

        ex, pending, it = self._ex, set(), iter(groups)
        # Keep a bounded window of work in flight so memory stays flat.
        for g in itertools.islice(it, 2 * self.workers):
            pending.add(ex.submit(_exec_in_worker, spec, g))
        while pending:
            finished, pending = wait(pending, timeout=0.25 if running else None, return_when=FIRST_COMPLETED)
            for fut in finished:
                store(fut.result())
                nxt = next(it, None)
                if nxt is not None:
                    pending.add(ex.submit(_exec_in_worker, spec, nxt))
            if running is not None:
                running(sum(self._slots))

    # -- Dask
    def _connect(self, scheduler, cluster, timeout):
        from armtrack._optional import require
        Client = require("distributed", "sweeps on a Dask scheduler (--scheduler)").Client

        if isinstance(cluster, Client):
            self._client = cluster
        elif cluster is not None:
            self._client, self._own_client = Client(cluster), True
        else:
            try:
                self._client, self._own_client = Client(scheduler, timeout=f"{timeout}s"), True
            except OSError as e:
                raise InputError(f"cannot reach Dask scheduler {scheduler}: {e}", path="scheduler") from None
        # Every worker imports what the runs need now, in parallel with the caller's
        # own work; the futures are held so the scheduler does not forget them.
        try:
            addrs = list(self._client.scheduler_info()["workers"])
        except Exception:
            addrs = []
        self._warm = [(a, self._client.submit(_preload, _PRELOAD, pure=False, workers=[a],
                                              allow_other_workers=False,
                                              key=f"armtrack-preload-{i}-{time.time_ns()}"))
                      for i, a in enumerate(addrs)]

    def _check_workers(self, timeout: float = 120.0):
        """Fail clearly if a worker cannot run armtrack (not installed, another version).

        The preloads were sent at connection and have mostly finished by now; a
        worker that is merely slow is not waited for past ``timeout``.
        """
        from distributed import wait

        import armtrack

        if not self._warm:
            return
        try:
            wait([f for _, f in self._warm], timeout=timeout)
        except TimeoutError:
            pass                      # slow workers: checked as far as they got
        for addr, fut in self._warm:
            if fut.status == "error":
                e = fut.exception()
                raise InputError(f"Dask worker {addr} cannot run armtrack sweeps: {type(e).__name__}: {e} "
                                 f"(install armtrack {armtrack.__version__} on the workers)", path="scheduler")
            if fut.status == "finished":
                v = fut.result()["version"]
                if v != armtrack.__version__:
                    raise InputError(f"Dask worker {addr} runs armtrack {v}, this process {armtrack.__version__}: "
                                     "results would not be reproducible; install the same version",
                                     path="scheduler")

    def _run_dask(self, spec, groups, store):
        from distributed import as_completed

        futs = [self._client.submit(_exec_group, spec, g, pure=False) for g in groups]
        for fut in as_completed(futs):
            try:
                res = fut.result()
            except ArmtrackError:
                raise
            except Exception as e:  # the cluster, not a run (runs return their own errors)
                raise ArmtrackError(f"a Dask task of this sweep failed on the cluster: {type(e).__name__}: {e}; "
                                    "finished runs are in the registry, continue with --resume") from None
            store(res)


#: Start a sweep's workers now (see :class:`Engine`).
start_engine = Engine


#: Dask worker settings for sweeps (pass to ``dask.config.set`` before starting a
#: cluster, or as ``DASK_DISTRIBUTED__...`` environment variables of ``dask worker``).
#: Every run is GIL-bound Python; Dask's statistical profiler (100 stack samples
#: a second) and its 20 ms tick / 100 ms memory polls take the GIL from it.
#: Measured on the seed-002 sweep: 5-20 % faster sweeps than the defaults (BENCHMARKS.md).
DASK_WORKER_CONFIG = {"distributed.worker.profile.enabled": False,
                      "distributed.admin.tick.interval": "200ms",
                      "distributed.worker.memory.monitor-interval": "1s",
                      "distributed.admin.system-monitor.interval": "5s"}


def write_table(out: Path, rows: list[dict]) -> Path:
    """``results.csv``: one line per run with its parameters and metrics."""
    pkeys = sorted({k for r in rows for k in r["overrides"]})
    mkeys = sorted({k for r in rows if r["metrics"] for k, v in r["metrics"].items()
                    if isinstance(v, (int, float)) and not isinstance(v, bool)})
    lines = [",".join(["id", "seed", "status", *pkeys, *mkeys, "seconds"])]
    for r in sorted(rows, key=lambda r: (json.dumps(r["overrides"], sort_keys=True, default=float), r["seed"])):
        vals = [r["id"], str(r["seed"]), r["status"]]
        vals += [json.dumps(r["overrides"].get(k), default=float).replace(",", ";") for k in pkeys]
        m = r["metrics"] or {}
        vals += ["" if m.get(k) is None else repr(float(m[k])) for k in mkeys]
        vals.append(f"{r['seconds']:.4f}" if r["seconds"] is not None else "")
        lines.append(",".join(vals))
    return atomic_write_text(out / "results.csv", "\n".join(lines) + "\n")
