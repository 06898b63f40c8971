"""``armtrack export``: a verified trajectory to a robot program.

Reads the folder written by ``armtrack verify`` (``verification.json`` and
``verified_trajectory.csv``), checks that the trajectory file is the one that
was verified (SHA-256), refuses a trajectory with violations unless
``--force`` is given, and writes the program atomically to the path given.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import click
import numpy as np

from armtrack.errors import InputError
from armtrack.fileio import describe

__all__ = ["COMMANDS", "export_cmd", "load_verified"]

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}
FORMATS = ("urscript", "rapid", "krl", "csv")


def load_verified(path):
    """(doc, robot, t (T,), q (T, n)) from a verification folder or its ``verification.json``."""
    from armtrack.errors import _short
    from armtrack.fileio import path_kind
    from armtrack.robot.io import get_model
    from armtrack.verify.commands import FORMAT
    from armtrack.verify.trajectory_io import _check_times, read_csv_table

    p = Path(path)
    is_dir = path_kind(p) == "dir"          # a path the OS refuses (too long, NUL) is an InputError

    def is_file(f):
        return path_kind(f) == "file"

    jf = p / "verification.json" if is_dir else p
    if not is_file(jf) and is_dir and is_file(p.parent / "verification.json") and is_file(p / "runlog.json"):
        jf = p.parent / "verification.json"  # the run/ log folder of a verified run folder
    if not is_file(jf):
        hint = ""
        if is_dir and (is_file(p / "runlog.json") or is_file(p / "run" / "runlog.json")):
            hint = f"; this is a run folder: verify it first with 'armtrack verify {path} -m MODEL'"
        raise InputError("expected a folder written by 'armtrack verify' (with verification.json) or the "
                         "verification.json file itself" + hint, file=str(path))
    try:
        doc = json.loads(jf.read_text("utf-8"))
    except ValueError as e:          # JSONDecodeError, UnicodeDecodeError, an integer of > 4300 digits
        raise InputError(f"invalid JSON: {e}", file=str(jf)) from None
    except RecursionError:
        raise InputError("invalid JSON: arrays or objects nested too deeply", file=str(jf)) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f"expected format {FORMAT!r}", file=str(jf), path="format")
    _check_doc(doc, str(jf))
    tf = jf.parent / doc["trajectory"]["file"]
    if path_kind(tf) != "file":
        raise InputError("the verified trajectory file is missing", file=str(tf))
    raw = tf.read_bytes()
    if hashlib.sha256(raw).hexdigest() != doc["trajectory"]["sha256"]:
        raise InputError("the trajectory file changed after it was verified; run 'armtrack verify' again",
                         file=str(tf))
    try:
        robot = get_model(doc["robot"]["model"])
    except InputError as e:
        if e.file is None:
            raise InputError(e.detail, file=str(jf), path="robot.model") from None
        raise
    if robot.n != doc["robot"]["n"]:
        raise InputError(f"model {_short(repr(doc['robot']['model']), 100)} now has {robot.n} joints, the "
                         f"verification {doc['robot']['n']}", file=str(jf), path="robot")
    header, data = read_csv_table(tf)
    expect = ["t"] + [f"q{i + 1}" for i in range(robot.n)]
    if header != expect:
        raise InputError(f"expected columns {', '.join(expect)}", file=str(tf), path="header")
    _check_times(data[:, 0], str(tf))
    return doc, robot, data[:, 0], data[:, 1:]


def _check_doc(doc: dict, file: str) -> None:
    """The fields of verification.json that export reads: their types, with the field named."""
    def get(path):
        cur = doc
        for k in path.split("."):
            if not isinstance(cur, dict) or k not in cur:
                raise InputError("missing field", file=file, path=path)
            cur = cur[k]
        return cur

    def number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)

    for path, ok, want in (
            ("feasible", lambda v: isinstance(v, bool), "true or false"),
            ("valid_ratio", lambda v: number(v) and 0 <= v <= 1, "a number in 0 .. 1"),
            ("samples", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0, "an integer >= 0"),
            ("trajectory.file", lambda v: isinstance(v, str) and v not in ("", ".", "..") and "\0" not in v
             and Path(v).name == v, "the name of a file in the verification folder"),
            ("trajectory.sha256", lambda v: isinstance(v, str), "a SHA-256 hex digest"),
            ("trajectory.source", lambda v: isinstance(v, str), "a string"),
            ("robot.model", lambda v: isinstance(v, str) and v != "", "a model name or file"),
            ("robot.n", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1, "an integer >= 1")):
        v = get(path)
        if not ok(v):
            raise InputError(f"expected {want}, got {describe(v)}", file=file, path=path)
    fv = doc.get("first_violation")
    if fv is None:
        if not doc["feasible"]:
            raise InputError("expected the first violation of an infeasible trajectory", file=file,
                             path="first_violation")
        return
    if not isinstance(fv, dict):
        raise InputError(f"expected an object or null, got {describe(fv)}", file=file, path="first_violation")
    if "t" in fv and not number(fv["t"]):
        raise InputError(f"expected a finite number, got {describe(fv['t'])}", file=file, path="first_violation.t")
    probs = fv.get("problems", [])
    if not isinstance(probs, list):
        raise InputError(f"expected an array, got {describe(probs)}", file=file, path="first_violation.problems")
    for i, pr in enumerate(probs):
        if not (isinstance(pr, dict) and isinstance(pr.get("check"), str) and isinstance(pr.get("text"), str)):
            raise InputError("expected an object with strings 'check' and 'text'", file=file,
                             path=f"first_violation.problems[{i}]")


@click.command("export", context_settings=CONTEXT)
@click.argument("verified", type=click.Path())
@click.option("-f", "--format", "fmt", type=click.Choice(FORMATS), required=True, help="Robot language.")
@click.option("-o", "--output", type=click.Path(), required=True,
              help="Program file (KRL: the .src; the .dat goes beside it). A folder gets NAME + suffix.")
@click.option("--name", default=None, help="Program / module name [default: the output file's stem].")
@click.option("--krl-motion", type=click.Choice(["spline", "ptp"]), default="spline", show_default=True)
@click.option("--force", is_flag=True, help="Export even though the verification found violations.")
@click.option("-q", "--quiet", is_flag=True, help="Print nothing on success.")
@click.pass_context
def export_cmd(ctx, verified, fmt, output, name, krl_motion, force, quiet):
    """Write the trajectory verified in VERIFIED as a robot program.

    VERIFIED is the output folder of 'armtrack verify' (or its verification.json).
    Formats: urscript (.script, servoj, rad), rapid (.mod, MoveAbsJ, deg),
    krl (.src + .dat, PTP or SPLINE on joint axes, deg), csv (t, q1..qn, rad).

    \b
    Examples:
      armtrack export runs/demo -f urscript -o demo.script
      armtrack export helix_verification -f krl -o HELIX.src --force
    """
    from armtrack import export as E
    from armtrack.export import krl
    from armtrack.fileio import atomic_write_text

    doc, robot, t, q = load_verified(verified)
    if not doc["feasible"] and not force:
        fv = doc["first_violation"] or {}
        why = "; ".join(p["text"] for p in fv.get("problems", []) if not p["check"].endswith("NEAR_MISS"))
        click.echo(f"armtrack: refusing to export: the trajectory has violations in "
                   f"{100 * (1 - doc['valid_ratio']):.2f} % of its samples; the first at t = {fv.get('t', 0):.6g} s: "
                   f"{why}. Fix the trajectory or pass --force.", err=True)
        ctx.exit(1)
    suffix = {"urscript": ".script", "rapid": ".mod", "krl": ".src", "csv": ".csv"}[fmt]
    out = Path(output)
    if out.is_dir():
        out = out / ((name or "armtrack_program") + suffix)
    prog = name or out.stem
    header = (f"armtrack export ({fmt}) of {doc['trajectory']['source']}\n"
              f"robot {robot.name}; {doc['samples']} samples; verification: "
              f"{'feasible' if doc['feasible'] else 'NOT FEASIBLE (exported with --force)'}")
    if fmt == "krl":
        src, dat = krl.to_krl(robot, t, q, name=prog, header=header, motion=krl_motion)
        dat_path = out.with_suffix(krl.DAT_SUFFIX)
        atomic_write_text(dat_path, dat)
        atomic_write_text(out, src)
        written = [out, dat_path]
    else:
        fn = {"urscript": E.to_urscript, "rapid": E.to_rapid, "csv": E.to_csv}[fmt]
        atomic_write_text(out, fn(robot, t, q, name=prog, header=header))
        written = [out]
    lo, hi = robot.qlim
    inside = bool(np.all((q >= lo) & (q <= hi)))
    if not quiet:
        click.echo(f"wrote {', '.join(map(str, written))} ({len(t)} points"
                   + ("" if inside else "; WARNING: some joint values are outside the limits") + ")")


COMMANDS = [export_cmd]
