"""The result of a simulation: :class:`RunLog`.

Shapes: T logged samples, B episodes, n joints.

=========  ==============  ==========================================
t          (T,)            time (s)
q, qd      (T, B, n)       joint position / velocity
qdd        (T, B, n)       joint acceleration at the sample
tau        (T, B, n)       command applied at the sample (after
                           saturation; torque, position or velocity
                           according to ``meta["command_type"]``)
tool_pos   (T, B, 3)       tool position, world (m)
tool_rpy   (T, B, 3)       tool roll-pitch-yaw (rad, ZYX)
ref        dict            reference fields present (q_d, qd_d, qdd_d), (T, B, n)
error      (T, B, n)|None  q_d - q when a joint reference exists
extra      dict            further arrays (T, B, ...): estimator outputs,
                           disturbance torques, payload mass, ...
meta       dict            JSON-able description (dt, rates, seeds, ...)
=========  ==============  ==========================================

``save(run_dir)`` writes ``runlog.npz`` and ``runlog.json`` atomically;
``RunLog.load(run_dir)`` returns an identical log.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from armtrack.errors import InputError
from armtrack.fileio import atomic_write_bytes, atomic_write_text

__all__ = ["RunLog"]

_ARRAYS = ("t", "q", "qd", "qdd", "tau", "tool_pos", "tool_rpy", "error")
NPZ, JSON = "runlog.npz", "runlog.json"


def _jsonable(obj):
    """Normalise ``obj`` to what JSON will give back (so save/load round-trips)."""
    return json.loads(json.dumps(obj, default=_default, allow_nan=True))


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, (tuple, set)):
        return list(o)
    return str(o)


@dataclass(eq=False)
class RunLog:
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    tool_pos: np.ndarray | None = None
    tool_rpy: np.ndarray | None = None
    ref: dict = field(default_factory=dict)
    error: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.meta = _jsonable(self.meta)

    @property
    def T(self) -> int:
        return len(self.t)

    @property
    def B(self) -> int:
        return self.q.shape[1]

    @property
    def n(self) -> int:
        return self.q.shape[2]

    def tool_T(self) -> np.ndarray:
        """Tool poses (T, B, 4, 4) rebuilt from position and RPY."""
        from armtrack.robot.kinematics import R_from_rpy
        out = np.zeros(self.tool_pos.shape[:-1] + (4, 4))
        out[..., :3, :3] = R_from_rpy(self.tool_rpy)
        out[..., :3, 3] = self.tool_pos
        out[..., 3, 3] = 1.0
        return out

    def episode(self, b: int) -> "RunLog":
        """The log of episode ``b`` alone (B = 1)."""
        sl = lambda a: None if a is None else a[:, b:b + 1]  # noqa: E731
        return RunLog(t=self.t.copy(), q=sl(self.q), qd=sl(self.qd), qdd=sl(self.qdd), tau=sl(self.tau),
                      tool_pos=sl(self.tool_pos), tool_rpy=sl(self.tool_rpy),
                      ref={k: sl(v) for k, v in self.ref.items()}, error=sl(self.error),
                      extra={k: sl(v) for k, v in self.extra.items()}, meta=dict(self.meta))

    def arrays(self) -> dict:
        """Every array, flat-named (``ref.q_d``, ``extra.<name>``)."""
        out = {k: getattr(self, k) for k in _ARRAYS if getattr(self, k) is not None}
        out.update({f"ref.{k}": v for k, v in self.ref.items()})
        out.update({f"extra.{k}": v for k, v in self.extra.items()})
        return out

    def equals(self, other: "RunLog") -> bool:
        """Bitwise equality of every array and of the metadata."""
        a, b = self.arrays(), other.arrays()
        if a.keys() != b.keys() or self.meta != other.meta:
            return False
        return all(a[k].shape == b[k].shape and a[k].dtype == b[k].dtype
                   and np.array_equal(a[k], b[k], equal_nan=True) for k in a)

    def save(self, run_dir) -> Path:
        """Write ``runlog.npz`` + ``runlog.json`` into ``run_dir`` (atomically each)."""
        run_dir = Path(run_dir)
        buf = io.BytesIO()
        np.savez(buf, **self.arrays())
        atomic_write_bytes(run_dir / NPZ, buf.getvalue())
        atomic_write_text(run_dir / JSON, json.dumps({"format": "armtrack.runlog/1", "meta": self.meta},
                                                     indent=1, allow_nan=True))
        return run_dir

    @staticmethod
    def locate(path) -> Path:
        """The folder holding the log: ``path`` itself, or ``path/run`` (the folder
        ``armtrack run --out PATH`` wrote).  A clear :class:`InputError` otherwise."""
        p = Path(path)
        for d in (p, p / "run"):
            if (d / NPZ).is_file() and (d / JSON).is_file():
                return d
        if not p.exists():
            raise InputError("no such folder (expected a run folder written by 'armtrack run')", file=str(p))
        if not p.is_dir():
            raise InputError("expected a run folder written by 'armtrack run', not a file", file=str(p))
        missing = [f for f in (NPZ, JSON) if not (p / f).is_file()]
        raise InputError(f"missing run log file ({', '.join(missing)}); expected a run folder written by "
                         f"'armtrack run' (holding run/{NPZ}) or its run/ log folder", file=str(p))

    @classmethod
    def load(cls, run_dir) -> "RunLog":
        """Load a saved log from ``run_dir`` (or ``run_dir/run``, see :meth:`locate`)."""
        run_dir = cls.locate(run_dir)
        try:
            doc = json.loads((run_dir / JSON).read_text("utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise InputError(f"invalid JSON: {e}", file=str(run_dir / JSON)) from None
        if doc.get("format") != "armtrack.runlog/1":
            raise InputError(f"expected format 'armtrack.runlog/1', got {doc.get('format')!r}",
                             file=str(run_dir / JSON), path="format")
        with np.load(run_dir / NPZ, allow_pickle=False) as z:
            arrs = {k: z[k] for k in z.files}
        kw = {k: arrs.pop(k, None) for k in _ARRAYS}
        ref = {k[4:]: v for k, v in arrs.items() if k.startswith("ref.")}
        extra = {k[6:]: v for k, v in arrs.items() if k.startswith("extra.")}
        return cls(**kw, ref=ref, extra=extra, meta=doc["meta"])
