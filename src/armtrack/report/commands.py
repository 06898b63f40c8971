"""``armtrack view``: the 3-D replay of a run, live (viser, loopback only) or as an offline HTML file."""

from __future__ import annotations

from pathlib import Path

import click

from armtrack.errors import InputError

__all__ = ["COMMANDS", "view"]

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


def load_inputs(run_dir, *, model=None, cell=None, verification=None):
    """Load a run, its robot and the optional cell; return ``(log, robot, cell)``."""
    from armtrack.robot.io import get_model
    from armtrack.sim.runlog import RunLog

    from armtrack.fileio import path_kind

    run_dir = Path(run_dir)
    if path_kind(run_dir) != "dir":
        raise InputError("expected a run directory (holding runlog.npz and runlog.json)", file=str(run_dir))
    log = RunLog.load(run_dir)
    name = model or log.meta.get("robot")
    if not model and name is not None and not isinstance(name, str):
        raise InputError("expected the robot's model name (a string); give --model",
                         file=str(RunLog.locate(run_dir) / "runlog.json"), path="meta.robot")
    if not name:
        raise InputError("the run log does not name its robot; give --model", file=str(run_dir / "runlog.json"),
                         path="meta.robot")
    try:
        robot = get_model(name)
    except InputError as e:
        if model:
            raise
        raise InputError(f"cannot load the run's robot {name!r} ({e.detail}); give --model",
                         file=str(run_dir / "runlog.json"), path="meta.robot") from None
    if robot.n != log.n:
        raise InputError(f"the run has {log.n} joints but the model {robot.name} has {robot.n}"
                         + ("" if model else "; give --model"), file=str(RunLog.locate(run_dir) / "runlog.npz"),
                         path="q")
    c = None
    if cell is not None:
        from armtrack.verify.cell import load_cell
        c = load_cell(cell, n_joints=robot.n)
    return log, robot, c


@click.command(context_settings=CONTEXT)
@click.argument("run_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--cell", "cell", type=click.Path(dir_okay=False, path_type=Path),
              help="Work cell TOML: workpiece and obstacles to draw, link radii.")
@click.option("--verification", type=click.Path(dir_okay=False, path_type=Path),
              help="verification.json: per-sample status (violations in red) and paint thickness.")
@click.option("--html", "html_out", type=click.Path(dir_okay=False, path_type=Path),
              help="Write a self-contained offline HTML viewer here instead of starting the live viewer.")
@click.option("--port", default=8080, show_default=True, type=click.IntRange(1, 65535),
              help="Port of the live viewer (bound to 127.0.0.1 only).")
@click.option("--episode", default=0, show_default=True, type=int, help="Episode of a batched run.")
@click.option("--model", default=None, help="Robot model (zoo name or file) if not the one in the run log.")
@click.option("-q", "--quiet", is_flag=True, help="No notes; print nothing after writing --html.")
@click.option("--max-samples", default=2500, show_default=True, type=click.IntRange(2, 200000),
              help="Show at most this many samples (violations are never dropped: a shown "
                   "sample carries the status of those it stands for).")
def view(run_dir, cell, verification, html_out, port, episode, model, max_samples, quiet):
    """Replay RUN_DIR in 3-D: robot, tool path, reference, target, cell and violations.

    Without --html a live viewer (viser) is served on http://127.0.0.1:PORT until Ctrl-C.
    With --html the replay is written as one offline HTML file (no network needed to view it).

    \b
    Examples:
      armtrack view runs/demo --html runs/demo/replay.html
      armtrack view runs/demo --cell cell.toml --verification runs/demo/verification.json
    """
    from armtrack.report.replay import build_scene

    log, robot, c = load_inputs(run_dir, model=model, cell=cell, verification=verification)
    scene = build_scene(log, robot, episode=episode, cell=c, verification=verification,
                        verification_file=None if verification is None else str(verification),
                        max_samples=max_samples)
    for n in scene.notes:
        if not quiet:
            click.echo(f"note: {n}", err=True)
    if html_out is not None:
        from armtrack.report.replay_html import write_html
        p = write_html(scene, html_out, title=f"armtrack replay: {run_dir.name} ({robot.name})")
        if not quiet:
            click.echo(f"wrote {p}")
        return
    from armtrack.report.replay import serve
    click.echo(f"armtrack view: serving http://127.0.0.1:{port}/ (Ctrl-C to stop)")
    serve(scene, host="127.0.0.1", port=port, block=True)


COMMANDS = [view]
