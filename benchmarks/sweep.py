"""Sweep benchmark: 200 runs of the seed 002 scenario, three ways, in one run.

    python benchmarks/sweep.py [--runs 200] [--batch 25] [--duration 10] [--repeats 3]

1. local, 1 worker      2. local, 2 worker processes      3. Dask LocalCluster, 2 workers (loopback),
with Dask's defaults and with ``armtrack.experiments.sweep.DASK_WORKER_CONFIG``.  Each engine
runs in a fresh process, as ``armtrack sweep`` does (workers started first, then the sweep file
read and checked), so imports and Numba cache loads count for all of them alike ("cold").
"warm" lines time a second sweep on the same workers (a small sweep ran first), as on a
cluster or a Python engine that has run sweeps before: the engines without their start-up.
Last, 1-3 with automatic batches (``--batch 0``, the default of ``armtrack sweep``: one chunk
per worker), and one chunk's cost against its size.

The 200 runs are a grid of 20 gain pairs x 10 seeds of ``scenarios/seed002_ct.toml``.
Runs that differ only in gains and seed share one batched simulation of
``--batch`` episodes (the same chunks in all three engines), so the scaling
ratio measures the engines, not the batching.  Another line runs a few
chunks unbatched (``--batch 1``) to show what batching buys per run.

Printed: wall time, runs per second, speed-up against the 1-worker line with the same
batching and warmth (and paired per repeat), and the
overhead per run = (wall - compute inside the workers / workers) / runs.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import tomli_w

from _common import table

ROOT = Path(__file__).resolve().parents[1]




def make_sweep(tmp: Path, runs: int, duration: float) -> Path:
    import tomllib

    base = tomllib.loads((ROOT / "scenarios" / "seed002_ct.toml").read_text())
    base["duration"] = duration
    base["metrics"]["window"] = [0.6 * duration, duration]
    base["robot"]["model"] = "planar2_liu"
    (tmp / "base.toml").write_text(tomli_w.dumps(base))
    seeds = 10
    points = max(1, runs // seeds)
    kp = [[20.0 + 2.0 * i, 20.0 + 2.0 * i] for i in range(points)]
    (tmp / "sweep.toml").write_text(tomli_w.dumps({"scenario": "base.toml", "seeds": seeds,
                                                   "grid": {"controller.params.Kp": kp}}))
    return tmp / "sweep.toml"


def child(a) -> None:
    """Time one engine in this fresh process: nothing imported or loaded beforehand."""
    import json

    t0 = time.perf_counter()
    from armtrack.experiments.sweep import load_sweep, run_sweep, start_engine

    kw = {"scheduler": a.scheduler} if a.child == "dask" else {"workers": int(a.child)}
    # In the order `armtrack sweep` does it: workers first, so they start up while
    # the sweep file is read and checked.
    with start_engine(**kw) as engine:
        if a.warmup:
            # Warm: a small sweep first on the same workers (modules imported, Numba
            # caches loaded), as on a cluster or an engine that has run sweeps before;
            # only the second sweep is timed.
            run_sweep(load_sweep(a.warmup), Path(a.out + "-warmup"), batch=a.batch, engine=engine)
            t0 = time.perf_counter()
        rows = run_sweep(load_sweep(a.sweep), Path(a.out), batch=a.batch, engine=engine)
        wall = time.perf_counter() - t0
    assert all(r["status"] == "done" for r in rows), [r["error"] for r in rows if r["error"]][:3]
    print(json.dumps({"runs": len(rows), "wall": wall, "compute": sum(r["seconds"] for r in rows)}))


def timed_child(sweep: Path, out: Path, engine: str, batch: int, scheduler: str | None = None,
                warmup: Path | None = None):
    import json
    import subprocess
    import sys

    cmd = [sys.executable, __file__, "--child", engine, "--sweep", str(sweep), "--out", str(out),
           "--batch", str(batch)] + (["--scheduler", scheduler] if scheduler else []) \
        + (["--warmup", str(warmup)] if warmup else [])
    r = subprocess.run(cmd, check=True, capture_output=True, text=True)
    d = json.loads(r.stdout.strip().splitlines()[-1])
    return d["runs"], d["wall"], d["compute"]


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--batch", type=int, default=25)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=1, help="repeat each engine; the median is reported")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--sweep", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--scheduler", help=argparse.SUPPRESS)
    ap.add_argument("--warmup", help=argparse.SUPPRESS)
    a = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if a.child:
        return child(a)
    import dask
    from distributed import LocalCluster

    from armtrack.experiments.sweep import DASK_WORKER_CONFIG, load_sweep, run_sweep

    tmp = Path(tempfile.mkdtemp(prefix="armtrack-sweep-bench-"))
    try:
        sweep = make_sweep(tmp, a.runs, a.duration)
        spec = load_sweep(sweep)
        n = len(spec.seeds) * len(next(iter(spec.grid.values())))
        # Fill Numba's on-disk cache once (not timed).  Every engine is then timed in a
        # fresh process, as `armtrack sweep` runs it: imports and cache loads count
        # for all three alike (in the workers for 2 and Dask, in-process for 1).
        (tmp / "warm").mkdir()
        warm = make_sweep(tmp / "warm", 10, 0.5)
        run_sweep(load_sweep(warm), tmp / "warm" / "out", batch=a.batch)
        res = {}
        B = a.batch
        engines = [("local, 1 worker", "1", 1, B), ("local, 2 workers", "2", 2, B),
                   ("Dask LocalCluster, 2 workers", "dask", 2, B),
                   ("Dask LocalCluster, 2 workers, DASK_WORKER_CONFIG", "dask-tuned", 2, B),
                   # Warm workers (a sweep has run on them before): the engines' throughput
                   # without their start-up.
                   ("warm: local, 1 worker", "1w", 1, B), ("warm: local, 2 workers", "2w", 2, B),
                   ("warm: Dask LocalCluster, 2 workers, DASK_WORKER_CONFIG", "dask-tunedw", 2, B),
                   # What `armtrack sweep` does by default (--batch 0: one chunk per worker).
                   ("local, 1 worker, automatic batches", "1", 1, 0),
                   ("local, 2 workers, automatic batches", "2", 2, 0),
                   ("Dask LocalCluster, 2 workers, DASK_WORKER_CONFIG, automatic batches", "dask-tuned", 2, 0)]
        for rep in range(a.repeats):
            # Rotate the order each repeat: the machine's speed drifts, and a fixed order
            # would hand one engine the same slot (and bias) every time.
            for name, eng, _, batch in engines[rep % len(engines):] + engines[:rep % len(engines)]:
                out = tmp / f"{eng}_{batch}_{rep}"
                wu = warm if eng.endswith("w") else None
                eng = eng.rstrip("w")
                if eng.startswith("dask"):
                    # A fresh cluster each time (its start is not timed; its workers are
                    # as cold as the local ones).  "dask-tuned": armtrack's recommended worker
                    # settings for sweeps (profiler off, slower ticks and polls).
                    with dask.config.set(DASK_WORKER_CONFIG if eng == "dask-tuned" else {}), \
                            LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                         host="127.0.0.1", dashboard_address=None) as cl:
                        r = timed_child(sweep, out, "dask", batch, cl.scheduler_address, wu)
                else:
                    r = timed_child(sweep, out, eng, batch, warmup=wu)
                res.setdefault(name, []).append(r)
        med = {name: sorted(v, key=lambda t: t[1])[len(v) // 2] for name, v in res.items()}
        def base_of(name, batch):            # the 1-worker line with the same batching and warmth
            return ("local, 1 worker, automatic batches" if not batch else
                    "warm: local, 1 worker" if name.startswith("warm") else "local, 1 worker")

        base_wall = med["local, 1 worker"][1]
        rows = []
        for name, eng, workers, batch in engines:
            m, wall, compute = med[name]
            overhead = (wall - compute / workers) / m
            rows.append((name, m, f"{wall:.2f}", f"{m / wall:.1f}", f"{med[base_of(name, batch)][1] / wall:.2f}x",
                         f"{1e3 * compute / m:.1f}", f"{1e3 * overhead:.1f}"))
        # Unbatched, on a subset, to show the cost per run without batching.
        sub = max(4, a.batch)
        (tmp / "sub").mkdir()
        r1, wall1, comp1 = timed_child(make_sweep(tmp / "sub", sub, a.duration), tmp / "unbatched", "1", 1)
        rows.append((f"local, 1 worker, unbatched ({r1} runs)", r1, f"{wall1:.2f}", f"{r1 / wall1:.2f}",
                     f"{(base_wall / n) / (wall1 / r1):.2f}x per run", f"{1e3 * comp1 / r1:.1f}",
                     f"{1e3 * (wall1 - comp1) / r1:.1f}"))
        # What one chunk costs against its size (one worker, warm, in this process):
        # the reason automatic batches are one chunk per worker.
        from armtrack.experiments.sweep import _exec_group, _groups, expand
        runs = expand(spec)
        sizes = []
        for size in (25, 50, 100, 200):
            if size <= len(runs):
                g = _groups(spec, runs, size)[0]
                t = time.perf_counter()
                _exec_group(spec, g)
                sizes.append((len(g), time.perf_counter() - t))
        load = os.getloadavg()[0]
        table(f"Sweep of {n} seed-002 runs ({a.duration:g} s each, batch {a.batch} unless automatic), each "
              f"engine a fresh process, median of {a.repeats} (engine order rotated); load average {load:.1f}",
              ["engine", "runs", "wall s", "runs / s", "speed-up vs 1 worker (same batching)", "compute ms / run",
               "overhead ms / run"], rows)
        table("One chunk (one batched simulation) against its size, one worker, warm",
              ["runs in the chunk", "wall s", "ms / run"],
              [(k, f"{t:.2f}", f"{1e3 * t / k:.1f}") for k, t in sizes])
        two = [(name, base_of(name, batch)) for name, _, w, batch in engines if w == 2]
        print("\nscaling vs 1 worker (target >= 1.8x): " + "; ".join(
            f"{name}: {med[ref][1] / med[name][1]:.2f}x" for name, ref in two))
        if a.repeats > 1:
            # Paired per repeat: each engine against the 1-worker run of the same rotation,
            # minutes apart at most, so the machine's slow drift largely cancels.
            def paired(name, ref):
                r = [t0[1] / t[1] for t0, t in zip(res[ref], res[name])]
                return f"{name}: {statistics.median(r):.2f}x ({min(r):.2f}-{max(r):.2f})"
            print("paired per repeat, median (min-max): " + "; ".join(paired(n, ref) for n, ref in two))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
