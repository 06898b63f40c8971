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
import zipfile
import zlib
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
        from armtrack.fileio import path_kind

        p = Path(path)
        kind = path_kind(p)        # a path the OS refuses (too long, NUL, ...) is an InputError
        if kind is None:
            raise InputError("no such folder (expected a run folder written by 'armtrack run')", file=str(p))
        if kind != "dir":
            raise InputError("expected a run folder written by 'armtrack run', not a file", file=str(p))
        for d in (p, p / "run"):
            if path_kind(d / NPZ) == "file" and path_kind(d / JSON) == "file":
                return d
        missing = [f for f in (NPZ, JSON) if path_kind(p / f) != "file"]
        raise InputError(f"missing run log file ({', '.join(missing)}); expected a run folder written by "
                         f"'armtrack run' (holding run/{NPZ}) or its run/ log folder", file=str(p))

    @classmethod
    def load(cls, run_dir) -> "RunLog":
        """Load a saved log from ``run_dir`` (or ``run_dir/run``, see :meth:`locate`).

        Every way the two files can be damaged -- not JSON, a wrong format,
        not a NumPy archive, pickled (object) arrays, missing arrays, arrays of
        the wrong type or shape -- is an :class:`InputError` naming the file
        and the array.
        """
        run_dir = cls.locate(run_dir)
        jf, nf = run_dir / JSON, run_dir / NPZ
        try:
            doc = json.loads(jf.read_text("utf-8"))
        except ValueError as e:      # JSONDecodeError, UnicodeDecodeError, an integer of > 4300 digits
            raise InputError(f"invalid JSON: {e}", file=str(jf)) from None
        except RecursionError:
            raise InputError("invalid JSON: arrays or objects nested too deeply", file=str(jf)) from None
        except OSError as e:
            raise InputError(f"cannot read: {e.strerror}", file=str(jf)) from None
        if not isinstance(doc, dict):
            raise InputError("expected a JSON object with 'format' and 'meta'", file=str(jf))
        if doc.get("format") != "armtrack.runlog/1":
            fmt = doc.get("format")
            raise InputError(f"expected format 'armtrack.runlog/1', got {str(fmt)[:80]!r}", file=str(jf),
                             path="format")
        if not isinstance(doc.get("meta"), dict):
            raise InputError("expected an object of run metadata", file=str(jf), path="meta")
        try:
            with np.load(nf, allow_pickle=False) as z:
                arrs = {k: z[k] for k in z.files}
        except ValueError as e:
            if "pickle" in str(e) or "Object arrays" in str(e):
                raise InputError("holds pickled (object) arrays, which are never loaded; expected the numeric "
                                 "arrays written by 'armtrack run'", file=str(nf)) from None
            raise InputError(f"not a valid NumPy archive ({e})", file=str(nf)) from None
        except (OSError, EOFError, zipfile.BadZipFile, KeyError, zlib.error) as e:
            # A truncated or corrupted archive (zipfile / numpy raise these).
            raise InputError(f"not a valid NumPy archive (.npz) ({type(e).__name__}: {e})", file=str(nf)) from None
        kw = _checked_arrays(arrs, str(nf))
        return cls(**kw, meta=doc["meta"])


def _checked_arrays(arrs: dict, file: str) -> dict:
    """The constructor arguments of a loaded log, its arrays checked against the documented shapes."""
    def numeric(k, a):
        if not isinstance(a, np.ndarray) or not (np.issubdtype(a.dtype, np.floating)
                                                 or np.issubdtype(a.dtype, np.integer) or a.dtype == bool):
            raise InputError(f"expected an array of real numbers, got dtype {getattr(a, 'dtype', type(a))}",
                             file=file, path=k)
        return a.astype(float) if not np.issubdtype(a.dtype, np.floating) else a

    for k in ("t", "q", "qd", "qdd", "tau"):
        if k not in arrs:
            raise InputError("missing array (expected t, q, qd, qdd and tau)", file=file, path=k)
    t = numeric("t", arrs.pop("t"))
    if t.ndim != 1 or len(t) == 0:
        raise InputError(f"expected a non-empty array of times (T,), got shape {t.shape}", file=file, path="t")
    if not np.all(np.isfinite(t)):
        raise InputError("expected finite times", file=file, path="t")
    T = len(t)
    q = numeric("q", arrs.pop("q"))
    if q.ndim != 3 or q.shape[0] != T or 0 in q.shape:
        raise InputError(f"expected shape (T, B, n) with T = {T} samples, got {q.shape}", file=file, path="q")
    B, n = q.shape[1:]
    kw = {"t": t, "q": q}
    for k in ("qd", "qdd", "tau", "error", "tool_pos", "tool_rpy"):
        if k not in arrs:
            kw[k] = None
            continue
        a = numeric(k, arrs.pop(k))
        want = (T, B, 3) if k.startswith("tool_") else (T, B, n)
        if a.shape != want:
            raise InputError(f"expected shape {want} (like q), got {a.shape}", file=file, path=k)
        kw[k] = a
    ref, extra = {}, {}
    for k, a in arrs.items():
        if k.startswith("ref.") and len(k) > 4:
            dest, name = ref, k[4:]
        elif k.startswith("extra.") and len(k) > 6:
            dest, name = extra, k[6:]
        else:
            raise InputError("unknown array (expected t, q, qd, qdd, tau, error, tool_pos, tool_rpy, ref.* "
                             "and extra.*)", file=file, path=k)
        a = numeric(k, a)
        if a.ndim < 2 or a.shape[:2] != (T, B) or (dest is ref and a.shape != (T, B, n)):
            want = f"({T}, {B}, {n})" if dest is ref else f"({T}, {B}, ...)"
            raise InputError(f"expected shape {want}, got {a.shape}", file=file, path=k)
        dest[name] = a
    kw["ref"], kw["extra"] = ref, extra
    return kw
