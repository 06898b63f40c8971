"""Sweeps: expansion, local processes, a real Dask LocalCluster on loopback, and
kill -9 in the middle of a sweep followed by --resume (nothing lost or duplicated)."""

import dataclasses
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
import tomli_w

from armtrack.errors import InputError
from armtrack.experiments.sweep import Registry, expand, load_sweep, run_sweep, start_engine

ROOT = Path(__file__).resolve().parents[2]

SCEN = {
    "name": "sweep base",
    "duration": 0.3,
    "robot": {"model": "planar2"},
    "reference": {"type": "circle", "space": "task", "params": {"center": [1.0, 0.5], "radius": 0.3}},
    "controller": {"type": "pd", "params": {"Kp": [100.0, 100.0], "Kd": [20.0, 20.0]}},
    "disturbances": [{"type": "torque_noise", "std": 0.5}],
    "output": {"log_every": 50},
}


def _files(tmp_path, grid=None, seeds=2, extra=None, base=None):
    (tmp_path / "base.toml").write_text(tomli_w.dumps(base or SCEN))
    sw = {"scenario": "base.toml", "seeds": seeds,
          "grid": grid or {"controller.params.Kp": [[50.0, 50.0], [100.0, 100.0], [200.0, 200.0]]}}
    sw.update(extra or {})
    (tmp_path / "sweep.toml").write_text(tomli_w.dumps(sw))
    return tmp_path / "sweep.toml"


def _table(rows):
    """The registry rows exactly, metrics included: for the same runs through the same
    code (a repeat, or rows read back from the registry)."""
    return sorted((r["id"], r["seed"], r["status"], json.dumps(r["metrics"], sort_keys=True)) for r in rows)


def _assert_same_table(a, b):
    """The same runs computed in chunks of other sizes (1 vs 2 workers, a resumed sweep,
    Dask): a chunk is one batched simulation, and other batch sizes are other array
    shapes, so the metrics agree to rounding, not bit for bit.  rel 1e-9 as for batched
    vs single runs: the closed loops are stable, rounding is not amplified."""
    assert sorted((r["id"], r["seed"], r["status"], r["error"]) for r in a) == \
        sorted((r["id"], r["seed"], r["status"], r["error"]) for r in b)
    mb = {r["id"]: r["metrics"] for r in b}
    for r in a:
        m, n = r["metrics"], mb[r["id"]]
        assert (m is None) == (n is None)
        if m is None:
            continue
        assert m.keys() == n.keys()
        for k, v in m.items():
            if isinstance(v, float):
                assert n[k] == pytest.approx(v, rel=1e-9, abs=1e-12), (r["id"], k)
            else:
                assert n[k] == v, (r["id"], k)


def test_expand_grid_times_seeds_with_stable_ids(tmp_path):
    spec = load_sweep(_files(tmp_path, seeds=3))
    runs = expand(spec)
    assert len(runs) == 3 * 3
    assert len({r.id for r in runs}) == 9
    assert [r.id for r in expand(spec)] == [r.id for r in runs]


def test_bad_sweep_files(tmp_path):
    f = _files(tmp_path, grid={"controller.params.Kq": [1.0]})
    with pytest.raises(InputError, match="grid.controller.params.Kq"):
        load_sweep(f)
    f = _files(tmp_path, grid={"controller.params.Kp": [[1.0, 2.0, 3.0]]})
    with pytest.raises(InputError, match="expected 2 values"):
        load_sweep(f)
    f = _files(tmp_path, extra={"seeds": -1})
    with pytest.raises(InputError, match="seeds"):
        load_sweep(f)
    f = _files(tmp_path, extra={"mode": "random", "samples": 3, "random": {"controller.params.Kd": {"low": 5}}})
    with pytest.raises(InputError, match="random.controller.params.Kd.high"):
        load_sweep(f)


@pytest.mark.two_paths
def test_local_one_and_two_workers_agree(tmp_path):
    spec = load_sweep(_files(tmp_path))
    a = run_sweep(spec, tmp_path / "w1", workers=1)              # one chunk of 6
    b = run_sweep(spec, tmp_path / "w2", workers=2)              # two chunks of 3
    _assert_same_table(a, b)
    assert all(r["status"] == "done" for r in a)
    assert (tmp_path / "w1" / "results.csv").read_text().count("\n") == 1 + 6
    # Higher Kp tracks better (a sanity check of the wiring, not a snapshot).
    by = {}
    for r in a:
        by.setdefault(r["overrides"]["controller.params.Kp"][0], []).append(r["metrics"]["rms_error"])
    assert min(by[200.0]) < min(by[50.0])


@pytest.mark.two_paths
def test_batched_sweep_equals_single_runs(tmp_path):
    spec = load_sweep(_files(tmp_path, seeds=3))
    single = run_sweep(spec, tmp_path / "single", batch=1)
    batched = run_sweep(spec, tmp_path / "batched", batch=64)
    a = {r["id"]: r["metrics"] for r in single}
    b = {r["id"]: r["metrics"] for r in batched}
    assert a.keys() == b.keys()
    for k in a:
        for m in ("rms_error", "max_error", "final_error"):
            assert b[k][m] == pytest.approx(a[k][m], rel=1e-9, abs=1e-12)


def test_chunks_are_balanced_and_auto_batch_is_one_chunk_per_slot(tmp_path):
    from armtrack.experiments.sweep import MAX_AUTO_BATCH, _groups, auto_batch

    grid = {"controller.params.Kp": [[float(k), float(k)] for k in range(10, 110, 10)]}
    spec = load_sweep(_files(tmp_path, grid=grid, seeds=20))
    runs = expand(spec)                                            # 200 runs, one batchable group
    assert [len(g) for g in _groups(spec, runs, 64)] == [50, 50, 50, 50]
    assert [len(g) for g in _groups(spec, runs, 60)] == [50, 50, 50, 50]
    assert [len(g) for g in _groups(spec, runs, 1)] == [1] * 200
    chunks = _groups(spec, runs, 33)                               # 7 chunks of 28-29
    assert sorted(r.id for g in chunks for r in g) == sorted(r.id for r in runs)
    assert max(map(len, chunks)) - min(map(len, chunks)) <= 1 and max(map(len, chunks)) <= 33
    assert auto_batch(spec, runs, 2) == 100 and auto_batch(spec, runs, 3) == 67
    assert auto_batch(spec, runs, 1) == 200 and auto_batch(spec, runs[:7], 4) == 2
    assert auto_batch(spec, runs * 2, 1) == MAX_AUTO_BATCH
    # Logs bound it too: 100 s at 1 kHz logged every tick is 100001 samples a run.
    base = dict(spec.base, duration=100.0, output=dict(spec.base["output"], log_every=1))
    long = dataclasses.replace(spec, base=base)
    assert auto_batch(long, runs, 1) == (512 * 2**20) // (100001 * 1024) == 5


@pytest.fixture
def calls(monkeypatch):
    """Counts batched simulations and single runs of the sweeps run in this process."""
    import armtrack.experiments.metrics as metrics_mod
    import armtrack.experiments.sweep as sweep_mod

    n = {"batch": 0, "single": 0}
    real_batch, real_run = metrics_mod.run_metrics_batch, sweep_mod.execute_run

    def count_batch(*a, **k):
        n["batch"] += 1
        return real_batch(*a, **k)

    def count_run(*a, **k):
        n["single"] += 1
        return real_run(*a, **k)

    monkeypatch.setattr(metrics_mod, "run_metrics_batch", count_batch)
    monkeypatch.setattr(sweep_mod, "execute_run", count_run)
    return n


def _assert_same_results(single, batched):
    a = {r["id"]: r for r in single}
    b = {r["id"]: r for r in batched}
    assert a.keys() == b.keys()
    for k in a:
        assert b[k]["status"] == a[k]["status"] and b[k]["error"] == a[k]["error"]
        if a[k]["status"] == "done":
            for m in ("rms_error", "max_error", "final_error"):
                assert b[k]["metrics"][m] == pytest.approx(a[k]["metrics"][m], rel=1e-9, abs=1e-12)
    return a


def _single_and_batched(tmp_path, spec, calls):
    """Run the sweep one run at a time, then batched (``calls`` counts the batched sweep
    only); check they agree and return the single runs by id."""
    single = run_sweep(spec, tmp_path / "single", batch=1)
    calls.update(batch=0, single=0)
    batched = run_sweep(spec, tmp_path / "batched", batch=64)
    return _assert_same_results(single, batched)


def test_a_diverging_episode_leaves_the_batch_and_fails_as_it_does_alone(tmp_path, calls):
    # Kd = 1e6 puts the closed loop far outside RK4's stability region at dt = 1 ms.
    grid = {"controller.params.Kd": [[20.0, 20.0], [1e6, 1e6], [40.0, 40.0]]}
    a = _single_and_batched(tmp_path, load_sweep(_files(tmp_path, grid=grid, seeds=2)), calls)
    # Two episodes diverge: each is taken out and run alone, then the four others finish as one batch.
    assert calls == {"batch": 3, "single": 2}
    assert sorted(r["status"] for r in a.values()) == ["done"] * 4 + ["failed"] * 2
    for r in a.values():
        if r["status"] == "failed":
            assert r["overrides"]["controller.params.Kd"] == [1e6, 1e6]
            assert "DivergenceError" in r["error"] and "at t =" in r["error"]


def test_payload_and_noise_sweeps_are_one_batched_simulation(tmp_path, calls):
    # A robot payload (an extra event ahead of the file's disturbances), torque noise
    # and a payload step; the noise level and the step's mass vary per episode.
    base = dict(SCEN, robot={"model": "planar2", "payload": 0.1},
                disturbances=[{"type": "torque_noise", "std": 0.5}, {"type": "payload_step", "t": 0.1, "mass": 0.0}])
    grid = {"disturbances[0].std": [0.1, [2.0, 0.5]], "disturbances[1].mass": [0.0, 1.5]}
    a = _single_and_batched(tmp_path, load_sweep(_files(tmp_path, grid=grid, base=base)), calls)
    assert calls == {"batch": 1, "single": 0}
    assert len({round(r["metrics"]["rms_error"], 9) for r in a.values()}) == 8    # every episode its own


def test_closed_form_model_payload_sweep_is_batched(tmp_path, calls):
    import tomllib

    base = tomllib.loads((ROOT / "scenarios" / "seed002_ct.toml").read_text())
    base.update(duration=6.0, metrics={"threshold": 0.01, "window": [4.5, 6.0]})   # the step is at 4 s
    grid = {"disturbances[0].mass": [0.0, 0.5, 2.0]}
    a = _single_and_batched(tmp_path, load_sweep(_files(tmp_path, grid=grid, seeds=1, base=base)), calls)
    assert calls == {"batch": 1, "single": 0}
    peak = {r["overrides"]["disturbances[0].mass"]: r["metrics"]["payload_peak_error"] for r in a.values()}
    assert peak[0.0] < peak[0.5] < peak[2.0]        # a heavier unmodelled payload: a larger error


@pytest.mark.parametrize("workers", [1, 2])
def test_progress_moves_inside_a_chunk_and_never_backwards(tmp_path, workers):
    # Only the recorded callback values are checked, never how long anything took.
    f = _files(tmp_path, seeds=2, base=dict(SCEN, duration=0.5))
    seen = []
    rows = run_sweep(load_sweep(f), tmp_path / "o", workers=workers, batch=3,
                     progress=lambda d, t, txt="": seen.append((d, t, txt)))
    assert all(r["status"] == "done" for r in rows) and len(rows) == 6
    done = [d for d, _, _ in seen]
    assert done == sorted(done) and done[0] == 0 and done[-1] == 6 and {t for _, t, _ in seen} == {6}
    assert seen[-1][2] == "6/6 runs"
    assert [txt for _, _, txt in seen if txt != seen[0][2]][0] == "1/6 runs"      # counted one by one
    if workers == 1:
        # In this process the chunk's simulation reports about every 1 % of its 500 steps,
        # so the first chunk (3 runs) moves in steps of ~0.03 before it finishes.  With
        # worker processes the parent samples the workers' posts at poll times, which
        # depend on timing: those posts are checked below, in the worker, instead.
        inside = sorted({d for d in done if 0 < d < 3})
        assert len(inside) >= 90 and inside[-1] > 2.9, inside[-5:]


def test_worker_posts_in_chunk_progress_to_its_slot(tmp_path, monkeypatch):
    """A local worker process posts how many runs of its chunk are done (what the parent's
    progress bar adds up) in its own slot, and clears the slot before returning."""
    import armtrack.experiments.sweep as sweep_mod

    spec = load_sweep(_files(tmp_path, seeds=2, base=dict(SCEN, duration=0.5)))
    group = expand(spec)[:3]
    posted = []

    class Slots:
        def __setitem__(self, i, x):
            posted.append((i, x))

    monkeypatch.setattr(sweep_mod, "_SLOT", (Slots(), 1))
    out = sweep_mod._exec_in_worker(spec, group)
    assert [r[0] for r in out] == [r.id for r in group] and all(r[1] == "done" for r in out)
    assert {i for i, _ in posted} == {1}
    values = [x for _, x in posted]
    assert values[-1] == 0.0                        # cleared: the parent never counts a chunk twice
    inside = values[:-1]
    assert inside == sorted(inside) and inside[-1] == pytest.approx(3.0)
    assert len({x for x in inside if 0 < x < 3}) >= 90


def test_existing_registry_requires_resume(tmp_path):
    spec = load_sweep(_files(tmp_path, seeds=1))
    run_sweep(spec, tmp_path / "o")
    with pytest.raises(InputError, match="--resume"):
        run_sweep(spec, tmp_path / "o")
    rows = run_sweep(spec, tmp_path / "o", resume=True)
    assert len(rows) == 3


def test_dask_localcluster_two_workers(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = load_sweep(_files(tmp_path))
    ref = run_sweep(spec, tmp_path / "local", workers=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        rows = run_sweep(spec, tmp_path / "dask", scheduler=cluster.scheduler_address)
    _assert_same_table(rows, ref)


def test_engine_started_before_the_sweep_is_read_runs_it_and_stays_open(tmp_path):
    # `armtrack sweep` starts its workers first (they import while the sweep file is
    # checked); the engine then serves run_sweep and is not closed by it.
    f = _files(tmp_path)
    ref = run_sweep(load_sweep(f), tmp_path / "ref", workers=1)
    with start_engine(workers=2) as eng:
        assert eng.kind == "local" and eng.slots == 2
        a = run_sweep(load_sweep(f), tmp_path / "a", engine=eng)
        b = run_sweep(load_sweep(f), tmp_path / "b", engine=eng)       # the same workers again
        pids = {eng._ex.submit(os.getpid).result() for _ in range(4)}
    _assert_same_table(a, ref)                   # two chunks of 3 vs one of 6
    assert _table(a) == _table(b)                # the same chunks on the same workers: a repeat
    assert len(pids) <= 2 and os.getpid() not in pids
    assert eng._ex is None                                               # closed by the with block
    with start_engine(workers=1) as eng:
        assert eng.kind == "inline" and eng.slots == 1 and eng.advice() is None


def test_dask_engine_preloads_every_worker_and_counts_its_threads(tmp_path):
    distributed = pytest.importorskip("distributed")
    f = _files(tmp_path)
    ref = run_sweep(load_sweep(f), tmp_path / "ref", workers=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=2, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster, \
            start_engine(scheduler=cluster.scheduler_address) as eng:
        assert eng.kind == "dask" and eng.slots == 4
        assert "profiler" in eng.advice()                                # Dask's default: profiler on
        # One preload task pinned to each worker, and each ran there.
        pids = {fut.result(timeout=120)["pid"] for _, fut in eng._warm}
        worker_pids = eng._client.run(os.getpid)
        assert pids == set(worker_pids.values()) and len(pids) == 2
        loaded = eng._client.run(lambda: "armtrack.sim._numba" in sys.modules)
        assert all(loaded.values())
        rows = run_sweep(load_sweep(f), tmp_path / "dask", engine=eng)
        client = eng._client
    _assert_same_table(rows, ref)
    assert client.status == "closed"                                     # the engine's own client


def test_dask_engine_has_no_advice_for_workers_with_the_recommended_config(tmp_path):
    distributed = pytest.importorskip("distributed")
    import dask

    from armtrack.experiments.sweep import DASK_WORKER_CONFIG

    with dask.config.set(DASK_WORKER_CONFIG), \
            distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                     dashboard_address=None) as cluster, \
            start_engine(scheduler=cluster.scheduler_address) as eng:
        assert eng.advice() is None


def test_dask_worker_that_cannot_import_armtrack_is_a_clear_error(tmp_path, monkeypatch):
    # Stands in for a cluster without armtrack: the workers' preload asks for a module
    # that does not exist.  The sweep stops before any run with one clear message.
    distributed = pytest.importorskip("distributed")
    from armtrack.experiments import sweep as S

    monkeypatch.setattr(S, "_PRELOAD", S._PRELOAD + ("armtrack_no_such_module",))
    f = _files(tmp_path)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        with start_engine(scheduler=cluster.scheduler_address) as eng, \
                pytest.raises(InputError, match=r"cannot run armtrack sweeps: ModuleNotFoundError.*install armtrack"):
            run_sweep(load_sweep(f), tmp_path / "o", engine=eng)
    assert not (tmp_path / "o").exists()                                 # nothing written


def test_unreachable_scheduler_is_an_input_error(tmp_path):
    import socket
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()                                                            # nothing listens there now
    pytest.importorskip("distributed")
    with pytest.raises(InputError, match="cannot reach Dask scheduler"):
        start_engine(scheduler=f"tcp://127.0.0.1:{port}", connect_timeout=2)


def test_cli_sweep_with_two_workers_bad_file_exits_2_and_writes_nothing(tmp_path):
    # The workers start before the file is checked: a bad file must still end in
    # one clear line, exit 2, no traceback and no output folder.
    f = _files(tmp_path, grid={"controller.params.Kp": [[1.0, 2.0, 3.0]]})
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "armtrack.cli", "sweep", str(f), "--out", str(out), "-q",
                        "--workers", "2"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "expected 2 values" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()
    f = _files(tmp_path, seeds=1)
    r = subprocess.run([sys.executable, "-m", "armtrack.cli", "sweep", str(f), "--out", str(out), "-q",
                        "--workers", "2"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    ref = run_sweep(load_sweep(f), tmp_path / "ref", workers=1)
    reg = Registry(out / "registry.sqlite")
    rows = reg.rows()
    reg.close()
    _assert_same_table(rows, ref)
    assert (out / "report.html").exists()


#: Runs ``armtrack sweep`` (argv[3:]) in this process, but halfway through chunk
#: number argv[2] it writes argv[1] and waits to be killed: the kill lands at a known
#: point (inside a chunk, after the chunks before it were stored), whatever the speed
#: of the machine.
_HOLD_MID_SWEEP = """
import sys, time
from pathlib import Path

import armtrack.experiments.sweep as S

marker, hold_at = Path(sys.argv[1]), int(sys.argv[2])
real, n = S._exec_group, [0]


def gated(spec, group, progress=None):
    n[0] += 1
    if n[0] < hold_at:
        return real(spec, group, progress)

    def hold(runs):                 # runs of this chunk done, a float
        if runs >= 0.5 * len(group):
            marker.write_text(str(n[0]))
            time.sleep(3600)

    return real(spec, group, hold)


S._exec_group = gated
from armtrack.cli import main

main(sys.argv[3:])
"""


def _finished_times(db):
    con = sqlite3.connect(str(db), timeout=30)
    try:
        return dict(con.execute("SELECT id, finished FROM runs"))
    finally:
        con.close()


def test_kill_9_mid_sweep_then_resume_loses_and_duplicates_nothing(tmp_path):
    grid = {"controller.params.Kp": [[float(k), float(k)] for k in range(40, 200, 10)]}   # 16 points
    f = _files(tmp_path, grid=grid, seeds=2)                                              # 32 runs
    spec = load_sweep(f)
    ref = run_sweep(spec, tmp_path / "ref", workers=1)
    out = tmp_path / "killed"
    marker = tmp_path / "holding"
    (tmp_path / "hold.py").write_text(_HOLD_MID_SWEEP)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # Chunks of 2 runs; the fourth chunk holds halfway, so 3 chunks = 6 runs are stored.
    p = subprocess.Popen([sys.executable, str(tmp_path / "hold.py"), str(marker), "4",
                          "sweep", str(f), "--out", str(out), "-q", "--batch", "2"],
                         cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300           # generous: only a hang or a crash reaches it
        while not marker.exists() and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert marker.exists(), f"the sweep never reached the 4th chunk: {p.poll()=}, " \
                                f"{p.stderr.read().decode()[-500:] if p.poll() is not None else ''}"
        db = out / "registry.sqlite"
        held = Registry(db)
        assert len(held.rows()) == 6                # what the process had stored when it was killed
        held.close()
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=30)
    assert p.returncode == -signal.SIGKILL
    reg = Registry(db)
    partial = reg.rows()
    reg.close()
    assert len(partial) == 6 and all(x["status"] == "done" for x in partial)
    stamps = _finished_times(db)
    r = subprocess.run([sys.executable, "-m", "armtrack.cli", "sweep", str(f), "--out", str(out), "--resume", "-q",
                        "--batch", "2"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    reg = Registry(db)
    final = reg.rows()
    reg.close()
    assert len(final) == 32 and len({x["id"] for x in final}) == 32
    _assert_same_table(final, ref)                  # chunks of 2 vs the reference's one chunk of 32
    # Rows finished before the kill were kept as they were, not run again: same metrics
    # (read back from the registry: exact) and the same finish time stamps.
    before = {x["id"]: x["metrics"] for x in partial}
    assert all(next(y for y in final if y["id"] == i)["metrics"] == m for i, m in before.items())
    after = _finished_times(db)
    assert {i: after[i] for i in stamps} == stamps
