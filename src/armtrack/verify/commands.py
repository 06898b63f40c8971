"""``armtrack verify``: offline verification of a trajectory in a work cell.

Writes ``verification.json``, ``verification.txt`` and
``verified_trajectory.csv`` (the joint trajectory that was checked, which
``armtrack export`` reads) atomically into the output folder, prints the
summary, and exits 0 when feasible, 1 with violations, 2 on bad input.
"""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from armtrack.errors import InputError

__all__ = ["COMMANDS", "verify_cmd", "summary_text", "result_json", "run_verify"]

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}
FORMAT = "armtrack.verification/1"
TRAJ_FILE = "verified_trajectory.csv"


def _f(x):
    """JSON-safe float (None for inf / nan)."""
    x = float(x)
    return x if np.isfinite(x) else None


def _arr(a, digits=9):
    return [None if not np.isfinite(v) else round(float(v), digits) for v in np.asarray(a, float).ravel()]


def result_json(v, *, model_spec: str, cell_file: str | None, traj_file: str | None, traj_sha: str | None) -> dict:
    """The JSON document of a :class:`~armtrack.verify.checks.Verification`."""
    from armtrack.verify.checks import VIOLATIONS, WARNINGS, Status, events

    r, tr = v.robot, v.traj
    jn = [ln.name or f"J{k + 1}" for k, ln in enumerate(r.links)]
    doc = {
        "format": FORMAT,
        "feasible": v.feasible,
        "valid_ratio": v.valid_ratio,
        "samples": int(tr.T),
        "duration": float(tr.t[-1] - tr.t[0]),
        "robot": {"name": r.name, "model": model_spec, "joints": jn, "n": r.n},
        "trajectory": {"source": tr.source, "kind": tr.kind, "file": traj_file, "sha256": traj_sha},
        "cell": cell_file,
        "status_bits": {s.name: int(s) for s in Status},
        "violation_mask": VIOLATIONS,
        "warning_mask": WARNINGS,
        "counts": v.counts(),
        "first_violation": v.first_violation(),
        "events": events(v)[:500],
        "ran": v.ran,
        "notes": v.notes,
        "checks": {"joint_margin": _arr(np.broadcast_to(np.asarray(v.checks.joint_margin, float), (r.n,))),
                   "max_joint_step": v.checks.max_joint_step,
                   "manipulability_min": v.checks.manipulability_min,
                   "condition_max": v.checks.condition_max, "min_clearance": v.checks.min_clearance,
                   "near_miss": v.checks.near_miss},
        "margins": {
            "position_min": _arr(v.position_margin.min(axis=0)),
            "velocity_min": None if v.velocity_margin is None else _arr(v.velocity_margin.min(axis=0)),
            "acceleration_min": None if v.acceleration_margin is None else _arr(v.acceleration_margin.min(axis=0)),
            "torque_min": None if v.torque_margin is None else _arr(v.torque_margin.min(axis=0)),
            "max_joint_step": _f(v.joint_step.max()),
        },
    }
    if v.manipulability is not None:
        i = int(np.argmin(v.manipulability))
        doc["singularity"] = {"manipulability_min": _f(v.manipulability[i]), "t": float(tr.t[i]),
                              "condition_max": _f(np.max(v.condition))}
    c = v.clearance
    if c is not None:
        out = {"env_queries": c.env_queries, "self_queries": c.self_queries,
               "env_pairs": c.env_pairs_total, "self_pairs": c.self_pairs_total}
        if np.isfinite(c.env).any():
            i = int(np.argmin(c.env))
            out["env_min"] = {"clearance": _f(c.env[i]), "t": float(tr.t[i]), "pair": c.env_pair_names(i)}
        if np.isfinite(c.self).any():
            i = int(np.argmin(c.self))
            out["self_min"] = {"clearance": _f(c.self[i]), "t": float(tr.t[i]), "pair": c.self_pair_names(i)}
        doc["clearance"] = out
    if v.paint is not None:
        doc["paint"] = v.paint.metrics()
        # The film itself, for the 3-D replay's colouring (cells in SurfaceGrid order).
        doc["paint"]["thickness_um"] = [round(float(x) * 1e6, 4) for x in v.paint.thickness]
        doc["paint"]["grid"] = [int(x) for x in v.paint.surface.shape]
    per = {"t": _arr(tr.t, 12), "status": [int(s) for s in v.status]}
    if c is not None:
        per["env_clearance"] = _arr(c.env, 6)
        per["self_clearance"] = _arr(c.self, 6)
    if v.manipulability is not None:
        per["manipulability"] = _arr(v.manipulability, 9)
    doc["per_sample"] = per
    return doc


def summary_text(doc: dict) -> str:
    """Human-readable summary of a verification document."""
    L = []
    ok = doc["feasible"]
    L.append(f"armtrack verification: {'FEASIBLE' if ok else 'NOT FEASIBLE'}")
    L.append(f"  robot        {doc['robot']['name']} ({doc['robot']['n']} joints)")
    L.append(f"  trajectory   {doc['trajectory']['source']} ({doc['trajectory']['kind']}), "
             f"{doc['samples']} samples over {doc['duration']:.6g} s")
    L.append(f"  cell         {doc['cell'] or '(none)'}")
    L.append(f"  valid ratio  {100 * doc['valid_ratio']:.2f} % of samples without a violation")
    fv = doc["first_violation"]
    if fv:
        L.append(f"  first violation at t = {fv['t']:.6g} s (sample {fv['index']}):")
        for p in fv["problems"]:
            if p["check"] not in ("NEAR_MISS", "SELF_NEAR_MISS"):
                L.append(f"    - {p['check']}: {p['text']}")
    L.append("  samples per check:")
    mask = doc["violation_mask"]
    for name, cnt in doc["counts"].items():
        bit = doc["status_bits"][name]
        tag = "violation" if bit & mask else "warning"
        L.append(f"    {name:<15} (bit {bit:>4}) {cnt:>7}   {tag}")
    m = doc["margins"]
    jn = doc["robot"]["joints"]

    def row(label, vals, deg=True):
        if vals is None:
            return
        s = "  ".join(f"{n}={(np.degrees(x) if deg else x):.3f}" if x is not None else f"{n}=inf"
                      for n, x in zip(jn, vals))
        L.append(f"    {label:<20} {s}")
    L.append("  smallest margins (negative = violated):")
    row("position [deg]", m["position_min"])
    row("velocity [deg/s]", m["velocity_min"])
    row("acceleration [deg/s2]", m["acceleration_min"])
    row("torque [N m]", m["torque_min"], deg=False)
    if "singularity" in doc:
        s = doc["singularity"]
        L.append(f"  singularity: smallest manipulability {s['manipulability_min']:.4g} at t = {s['t']:.4g} s, "
                 f"largest condition number {s['condition_max'] if s['condition_max'] is None else round(s['condition_max'], 3)}")
    c = doc.get("clearance")
    if c:
        if "env_min" in c:
            e = c["env_min"]
            L.append(f"  clearance to the cell: {1e3 * e['clearance']:.1f} mm at t = {e['t']:.4g} s "
                     f"({e['pair'][0]} - {e['pair'][1]})")
        if "self_min" in c:
            e = c["self_min"]
            L.append(f"  self clearance: {1e3 * e['clearance']:.1f} mm at t = {e['t']:.4g} s "
                     f"({e['pair'][0]} - {e['pair'][1]})")
        L.append(f"  exact distance queries: {c['env_queries']} robot-cell, {c['self_queries']} link-link")
    p = doc.get("paint")
    if p:
        L.append("  paint:")
        L.append(f"    coverage {100 * p['coverage']:.1f} %, mean film {1e6 * p['mean']:.2f} um, "
                 f"CV {p['cv']:.3f}, min/mean {p['min_over_mean']:.3f}, max {1e6 * p['max']:.2f} um")
        L.append(f"    covered area: mean {1e6 * (p['mean_covered'] or 0):.2f} um, CV {p['cv_covered']:.3f}")
        L.append(f"    transfer efficiency {100 * p['transfer_efficiency']:.1f} % "
                 f"(deposited {1e6 * p['deposited']:.3f} of {1e6 * p['sprayed']:.3f} cm^3)")
    ev = [e for e in doc["events"] if e["check"] not in ("NEAR_MISS", "SELF_NEAR_MISS")]
    if ev:
        L.append(f"  violation events ({len(ev)}{'+' if len(doc['events']) >= 500 else ''}):")
        for e in ev[:20]:
            w = e["worst"]["text"] if e["worst"] else ""
            L.append(f"    t = {e['t_start']:.4g} .. {e['t_end']:.4g} s  {e['check']:<14} worst: {w}")
        if len(ev) > 20:
            L.append(f"    ... {len(ev) - 20} more in verification.json")
    for n in doc["notes"]:
        L.append(f"  note: {n}")
    return "\n".join(L) + "\n"


def _run_model(tp: Path) -> str:
    """The robot a run folder names in its log (for ``verify RUN`` without ``-m``)."""
    from armtrack.fileio import path_kind
    from armtrack.sim.runlog import RunLog

    if path_kind(tp) != "dir":
        raise InputError("give the robot with -m MODEL (a zoo name or a model file); only a run folder "
                         "names its own robot", path="model")
    d = RunLog.locate(tp)
    try:
        name = json.loads((d / "runlog.json").read_text("utf-8"))["meta"]["robot"]
    except (OSError, ValueError, KeyError, TypeError):
        name = None
    if not isinstance(name, str) or not name:
        raise InputError("the run log does not name its robot; give -m MODEL", file=str(d / "runlog.json"),
                         path="meta.robot")
    return name


def run_verify(trajectory, model, cell=None, out=None, *, episode=0, branch=None, paint=True):
    """Load inputs, verify, write the outputs.  Returns (Verification, doc, out_dir)."""
    from armtrack.fileio import atomic_write_text, path_kind
    from armtrack.robot.io import get_model
    from armtrack.verify.cell import load_cell
    from armtrack.verify.checks import verify
    from armtrack.verify.trajectory_io import from_runlog, joint_csv_text, read_trajectory

    tp = Path(trajectory)
    if model is None:
        model = _run_model(tp)
    robot = get_model(model)
    cellobj = load_cell(cell, n_joints=robot.n) if cell else None
    if path_kind(tp) == "dir":          # a name the OS refuses (too long, NUL) is an InputError
        traj = from_runlog(tp, episode)
        if traj.q.shape[1] != robot.n:
            raise InputError(f"the run has {traj.q.shape[1]} joints but {robot.name} has {robot.n}",
                             file=str(tp), path="q")
        out_dir = Path(out) if out else tp
    else:
        traj = read_trajectory(tp, robot, branch=branch)
        out_dir = Path(out) if out else tp.parent / f"{tp.stem}_verification"
    if traj.ik_reachable is None and branch is not None:
        raise InputError("--branch applies to tool-pose trajectories only", path="branch")
    v = verify(robot, traj, cellobj, paint=paint)
    text = joint_csv_text(traj.t, traj.q, header_comment=f"verified joint trajectory of {robot.name} (rad)\n"
                                                          f"source: {traj.source}")
    import hashlib
    sha = hashlib.sha256(text.encode("utf-8")).hexdigest()
    doc = result_json(v, model_spec=str(model), cell_file=str(cell) if cell else None,
                      traj_file=TRAJ_FILE, traj_sha=sha)
    atomic_write_text(out_dir / TRAJ_FILE, text)
    atomic_write_text(out_dir / "verification.json", json.dumps(doc, indent=1))
    atomic_write_text(out_dir / "verification.txt", summary_text(doc))
    return v, doc, out_dir


@click.command("verify", context_settings=CONTEXT)
@click.argument("trajectory", type=click.Path())
@click.option("-m", "--model", default=None,
              help="Robot: a zoo name (e.g. ur5) or a model .toml/.urdf file [default for a run folder: "
                   "the robot its log names].")
@click.option("-c", "--cell", type=click.Path(), default=None,
              help="Cell TOML: workpiece, obstacles, link radii, thresholds, paint settings.")
@click.option("-o", "--out", type=click.Path(), default=None,
              help="Output folder [default: the run folder, or TRAJ_verification/ beside a CSV file].")
@click.option("--episode", default=0, show_default=True, help="Episode of a run log to verify.")
@click.option("--branch", type=int, default=None,
              help="Closed-form IK branch of the first sample (tool-pose input); default: the best run.")
@click.option("--no-paint", is_flag=True, help="Skip the paint film evaluation.")
@click.option("-q", "--quiet", is_flag=True, help="Print only the verdict line.")
@click.pass_context
def verify_cmd(ctx, trajectory, model, cell, out, episode, branch, no_paint, quiet):
    """Verify TRAJECTORY (a run folder or a CSV file) for MODEL in a work cell.

    A CSV file has a header: t,q1..qn (joints, rad; q1_deg.. for degrees) or
    t,x,y,z[,roll,pitch,yaw] (tool poses, m and rad, solved by IK with
    continuous branch selection).  Every sample gets a status bitmask
    (reach, continuity, joint position/velocity/acceleration/torque limits,
    singularity, collisions with the cell and between links) and margins.

    Exit status: 0 feasible, 1 violations found, 2 bad input.

    \b
    Examples:
      armtrack verify runs/c                      # a folder written by `armtrack run`
      armtrack verify runs/demo -m ur5 -c cell.toml
      armtrack verify scenarios/seed003_helix.csv -m elbow3 -c scenarios/seed003_cell.toml --branch 1
    """
    v, doc, out_dir = run_verify(trajectory, model, cell, out, episode=episode, branch=branch,
                                 paint=not no_paint)
    if quiet:
        click.echo(f"{'feasible' if v.feasible else 'NOT feasible'}: valid ratio {100 * v.valid_ratio:.2f} %")
    else:
        click.echo(summary_text(doc), nl=False)
        click.echo(f"  wrote {out_dir / 'verification.json'}, verification.txt, {TRAJ_FILE}")
    if not v.feasible:
        ctx.exit(1)


COMMANDS = [verify_cmd]
