"""Sweeps on a Dask cluster: the Dask side of :class:`armtrack.experiments.sweep.Engine`.

Connecting sends every worker a preload task (it imports what the runs need
and says which armtrack it runs), so a worker without armtrack, or with
another version, is one clear error before any run; chunks are Dask tasks,
stored by the coordinating process as they complete.
"""

from __future__ import annotations

import importlib
import time

from armtrack.errors import ArmtrackError, InputError

__all__ = ["DaskEngine", "DASK_WORKER_CONFIG"]


#: Dask worker settings for sweeps (pass to ``dask.config.set`` before starting a
#: cluster, or as ``DASK_DISTRIBUTED__...`` environment variables of ``dask worker``).
#: Every run is GIL-bound Python; Dask's statistical profiler (100 stack samples
#: a second) and its 20 ms tick / 100 ms memory polls take the GIL from it.
#: Measured on the seed-002 sweep: 5-20 % faster sweeps than the defaults (BENCHMARKS.md).
DASK_WORKER_CONFIG = {"distributed.worker.profile.enabled": False,
                      "distributed.admin.tick.interval": "200ms",
                      "distributed.worker.memory.monitor-interval": "1s",
                      "distributed.admin.system-monitor.interval": "5s"}


def _preload(modules) -> dict:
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


class DaskEngine:
    """The Dask methods of an engine (a mixin: the engine holds ``_client``, ``_own_client``, ``_warm``)."""

    def _connect(self, scheduler, cluster, timeout, preload):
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
        self._warm = [(a, self._client.submit(_preload, preload, pure=False, workers=[a],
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

    def _dask_advice(self) -> str | None:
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

    def _dask_slots(self) -> int:
        try:
            n = sum(w.get("nthreads", 1) for w in self._client.scheduler_info()["workers"].values())
        except Exception:
            n = 0
        return max(2, n)

    def _run_dask(self, spec, groups, store, exec_group):
        """``exec_group(spec, group)`` as one Dask task per chunk; ``store`` each result as it completes."""
        from distributed import as_completed

        futs = [self._client.submit(exec_group, spec, g, pure=False) for g in groups]
        for fut in as_completed(futs):
            try:
                res = fut.result()
            except ArmtrackError:
                raise
            except Exception as e:  # the cluster, not a run (runs return their own errors)
                raise ArmtrackError(f"a Dask task of this sweep failed on the cluster: {type(e).__name__}: {e}; "
                                    "finished runs are in the registry, continue with --resume") from None
            store(res)
