"""``armtrack run``: one scenario file to a run folder.

The folder holds ``run/`` (the RunLog), ``scenario.resolved.toml`` (the
scenario with every default filled in: ``armtrack run`` of it repeats the
run exactly), ``metrics.json``, ``replay.html``, ``report.html`` and its
figures, and, for a scenario with ``[verify]``, ``verify/``.
"""

from __future__ import annotations

import json
from pathlib import Path

from armtrack.errors import InputError
from armtrack.experiments.metrics import metrics_of
from armtrack.experiments.build import simulate_scenario
from armtrack.experiments.run_report import write_run_report
from armtrack.experiments.schema import load_scenario, scenario_to_toml
from armtrack.fileio import atomic_write_text

__all__ = ["run_scenario"]


def run_scenario(path, out_dir, progress=None) -> dict:
    """``armtrack run``: validate, simulate, save the run, metrics, figures and report.

    Nothing is written when validation fails; the run directory appears only
    after the simulation succeeded.

    Parameters
    ----------
    path : path of the scenario file
    out_dir : the run folder
    progress : callable(done, total, text), optional

    Returns
    -------
    dict
        The run's metrics (also in ``metrics.json``).
    """
    spec = load_scenario(path)
    out = Path(out_dir)
    if progress:
        progress(0.1, 1.0, "simulating")
    try:
        sc, log = simulate_scenario(spec)
    except InputError as e:
        # Found only while building the run (an unreachable start, ...): still name the file.
        if e.file is None:
            raise InputError(e.detail, file=str(path), path=e.path) from None
        raise
    if progress:
        progress(0.7, 1.0, "writing")
    met = metrics_of(sc, log)
    log.save(out / "run")
    atomic_write_text(out / "scenario.resolved.toml", scenario_to_toml(spec))
    atomic_write_text(out / "metrics.json", json.dumps(met, indent=2, default=float))
    ver_doc, cellobj = None, None
    if spec.verify is not None:
        if progress:
            progress(0.8, 1.0, "verifying")
        from armtrack.verify.cell import load_cell
        from armtrack.verify.commands import run_verify
        cellobj = load_cell(spec.verify.cell, n_joints=sc.robot.n)
        _, ver_doc, _ = run_verify(out / "run", spec.robot.model, spec.verify.cell, out / "verify")
    from armtrack.report.replay import build_scene
    from armtrack.report.replay_html import write_html
    write_html(build_scene(log, sc.robot, cell=cellobj, verification=ver_doc), out / "replay.html",
               title=f"armtrack replay: {spec.name}")
    write_run_report(out, sc, log, met, verification=ver_doc)
    if progress:
        progress(1.0, 1.0, "done")
    return met
