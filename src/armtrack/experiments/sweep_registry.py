"""The SQLite run registry of a sweep (``registry.sqlite``) and its ``results.csv``.

One row per run id, written only by the coordinating process, one committed
transaction per finished run: a sweep killed at any moment and resumed skips
the finished runs and loses or duplicates none.
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path
from typing import TYPE_CHECKING

from armtrack.fileio import atomic_write_text

if TYPE_CHECKING:
    from armtrack.experiments.sweep_spec import RunSpec

__all__ = ["Registry", "write_table"]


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
