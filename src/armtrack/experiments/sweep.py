"""Parameter sweeps and Monte Carlo: local processes or a Dask cluster, with
an SQLite run registry that makes every sweep resumable.

A sweep file::

    scenario = "seed002.toml"           # the base scenario, relative to this file
    seeds = 5                           # every point runs with seeds 0..4 (or a list)
    mode = "grid"                       # "grid" (Cartesian product) or "random"
    samples = 20                        # random mode: number of points
    sample_seed = 0                     # random mode: the sampler's seed
    func = "armtrack.experiments.metrics:run_metrics"   # optional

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

The parts: :mod:`~armtrack.experiments.sweep_spec` (the file, its runs and
their chunks), :mod:`~armtrack.experiments.sweep_registry` (SQLite registry,
``results.csv``), :mod:`~armtrack.experiments.sweep_dask` (the Dask side of
the engine); this module executes runs and chunks (in this process, local
worker processes or on Dask) and holds :func:`run_sweep`.
"""

from __future__ import annotations

import itertools
import json
import time
import traceback
from pathlib import Path

from armtrack.errors import ArmtrackError, InputError, NumericalError
from armtrack.experiments import metrics as _metrics
from armtrack.experiments.sweep_dask import DASK_WORKER_CONFIG, DaskEngine
from armtrack.experiments.sweep_registry import Registry, write_table
from armtrack.experiments.sweep_spec import (AUTO_BATCH_BYTES, DEFAULT_FUNC, MAX_AUTO_BATCH, RunSpec, SweepSpec,
                                             _groups, auto_batch, batches, expand, get_path, load_sweep,
                                             resolve_func, set_path)
from armtrack.fileio import atomic_write_text

__all__ = ["SweepSpec", "RunSpec", "load_sweep", "expand", "run_sweep", "start_engine", "Engine", "Registry",
           "set_path", "get_path", "execute_run", "execute_batch", "write_table", "auto_batch", "DEFAULT_FUNC",
           "DASK_WORKER_CONFIG", "MAX_AUTO_BATCH", "AUTO_BATCH_BYTES"]

_resolve = resolve_func


def execute_run(func: str, scenario: dict, run_id: str):
    """Run one scenario; an armtrack error is a *result* (status "failed"), not a crash."""
    t0 = time.perf_counter()
    try:
        metrics = resolve_func(func)(scenario)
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
    live, out = list(range(len(run_ids))), {}
    while live:
        t0 = time.perf_counter()
        cb = None if progress is None else (lambda f, a=len(out), m=len(live): progress(a + f * m))
        try:
            mets = _metrics.run_metrics_batch([scenarios[i] for i in live], [overrides[i] for i in live],
                                              progress=cb)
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


def _exec_group(spec: SweepSpec, group: list, progress=None):
    """Run one chunk; ``progress(runs)`` is told how many of its runs are done."""
    # One thread per worker in every engine (a Dask worker does not limit Numba).
    with _single_thread():
        if len(group) == 1 or not batches(spec):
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
            "armtrack.experiments.metrics", "armtrack.sim", "armtrack.sim._numba",
            "armtrack.control", "armtrack.robot.dynamics", "armtrack.robot.ik",
            "armtrack.trajectory")


class Engine(DaskEngine):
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
            self._connect(scheduler, cluster, connect_timeout, _PRELOAD)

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
        return self._dask_advice()

    @property
    def slots(self) -> int:
        """How many runs can execute at once (sizes the automatic batches)."""
        if self.kind == "inline":
            return 1
        if self.kind == "local":
            return self.workers
        return self._dask_slots()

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
            self._run_dask(spec, groups, store, _exec_group)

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


#: Start a sweep's workers now (see :class:`Engine`).
start_engine = Engine
