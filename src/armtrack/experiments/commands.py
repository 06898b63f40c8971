"""``armtrack reproduce``: the seed papers' experiments."""

from __future__ import annotations

import json
import time
from pathlib import Path

import click

from armtrack.errors import InputError

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


def _progress_factory(quiet: bool):
    if quiet:
        return None, None
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    prog = Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                    TimeElapsedColumn(), transient=False)
    return prog, prog


#: ``armtrack reproduce NAME``: the seed papers, ``all`` (those papers only) and the studies (by name only).
REPRODUCE_NAMES = ["seed000", "seed002", "seed003", "all", "transfer"]


@click.command(context_settings=CONTEXT)
@click.argument("name", type=click.Choice(REPRODUCE_NAMES))
@click.option("--out", "out", type=click.Path(file_okay=False), default="out", show_default=True,
              help="Output folder; results go to OUT/NAME/.")
@click.option("--quick", is_flag=True, help="Smaller run (fewer seeds / iterations) for a fast check.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars.")
def reproduce(name, out, quick, quiet):
    """Reproduce a seed paper's experiment (or run a study): results.json, report.html and figures.

    `all` runs the three seed papers (seed000, seed002, seed003) and writes
    an index; the study `transfer` (issue 17: feedforward learnt on other
    paths, leave one path out) is not part of `all` and runs only by name.

    \b
    Examples:
      armtrack reproduce seed002 --out out
      armtrack reproduce seed003 --out out
      armtrack reproduce all --out out        # the seed papers; also writes out/index.html
      armtrack reproduce transfer --out out   # the study only (about 5 minutes; --quick < 1 minute)
    """
    from armtrack.experiments import reproduce as R

    out = Path(out)
    # `all` is the seed papers only (R.REPRODUCTIONS), never the studies (R.STUDIES).
    names = R.available() if name == "all" else [name]
    prog, ctx = _progress_factory(quiet)
    summary = {}
    if prog is not None:
        prog.start()
    try:
        for nm in names:
            run = R.get(nm)
            task = None
            if prog is not None:
                task = prog.add_task(nm, total=1.0)

                def progress(done, total, text="", _t=task):
                    prog.update(_t, completed=done / max(total, 1e-12), description=f"{nm}: {text}"[:60])
            else:
                progress = None
            t0 = time.perf_counter()
            res = run(out / nm, quick=quick, progress=progress)
            summary[nm] = {"seconds": time.perf_counter() - t0, "report": f"{nm}/report.html",
                           "results": res}
            if prog is not None:
                prog.update(task, completed=1.0, description=f"{nm}: done")
    finally:
        if prog is not None:
            prog.stop()
    if name == "all":
        from armtrack.experiments.index import write_index
        path = write_index(out, summary)
        click.echo(f"index report: {path}")
    for nm, s in summary.items():
        click.echo(f"{nm}: {out / s['report']}  ({s['seconds']:.1f} s)")


@click.command(context_settings=CONTEXT)
@click.argument("scenario", type=click.Path(dir_okay=False))
@click.option("--out", "out", type=click.Path(file_okay=False), required=True,
              help="Run folder: run/ (log), metrics.json, scenario.resolved.toml, report.html.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar.")
def run(scenario, out, quiet):
    """Run one scenario file.

    The resolved scenario is saved beside the results, so the run can be
    repeated exactly with `armtrack run OUT/scenario.resolved.toml`.

    \b
    Examples:
      armtrack run scenarios/seed002_ct.toml --out runs/ct
      armtrack run runs/ct/scenario.resolved.toml --out runs/ct_again
    """
    from armtrack.experiments.run import run_scenario

    prog, _ = _progress_factory(quiet)
    if prog is None:
        met = run_scenario(scenario, out)
    else:
        with prog:
            task = prog.add_task("run", total=1.0)
            met = run_scenario(scenario, out, progress=lambda d, t, txt="": prog.update(
                task, completed=d / t, description=txt))
    _print_metrics({Path(out).name: met})
    click.echo(f"report: {Path(out) / 'report.html'}")


def _print_metrics(runs: dict):
    from rich.console import Console
    from rich.table import Table

    from armtrack.report.html import fmt

    keys = []
    for m in runs.values():
        for k in m:
            if k not in keys and k != "unit":
                keys.append(k)
    t = Table()
    t.add_column("metric")
    for name in runs:
        t.add_column(name)
    for k in keys:
        t.add_row(k, *[fmt(m.get(k)) for m in runs.values()])
    Console().print(t)


@click.command(context_settings=CONTEXT)
@click.argument("runs", nargs=-1, required=True, type=click.Path(file_okay=False))
def compare(runs):
    """Side-by-side metrics of run folders (each with metrics.json).

    \b
    Example:
      armtrack compare runs/ct runs/rbf
    """
    from armtrack.fileio import path_kind

    def is_file(p):
        return path_kind(p) == "file"       # a name the OS refuses (too long, NUL) is an InputError

    table = {}
    for r in runs:
        f = Path(r) / "metrics.json"
        if not is_file(f) and is_file(Path(r).parent / "metrics.json") and is_file(Path(r) / "runlog.json"):
            f = Path(r).parent / "metrics.json"  # the run/ log folder inside a run folder
        if not is_file(f):
            raise InputError("no metrics.json here (expected a folder written by `armtrack run`)", file=str(r))
        try:
            m = json.loads(f.read_text("utf-8"))
        except ValueError as e:      # JSONDecodeError, UnicodeDecodeError, an integer of > 4300 digits
            raise InputError(f"invalid JSON: {e}", file=str(f)) from None
        except RecursionError:
            raise InputError("invalid JSON: nested too deeply", file=str(f)) from None
        if not isinstance(m, dict):
            raise InputError("expected a JSON object of metrics (name: value)", file=str(f))
        table[f.parent.name or str(r)] = m
    _print_metrics(table)


@click.command(context_settings=CONTEXT)
@click.argument("sweep_file", type=click.Path(dir_okay=False))
@click.option("--out", "out", type=click.Path(file_okay=False), required=True,
              help="Sweep folder: registry.sqlite, results.csv, figures.")
@click.option("--workers", type=click.IntRange(1, 256), default=1, show_default=True,
              help="Local worker processes.")
@click.option("--scheduler", default=None, help="tcp://HOST:PORT of a Dask distributed scheduler.")
@click.option("--resume", is_flag=True, help="Continue a sweep: skip the runs its registry holds.")
@click.option("--batch", type=click.IntRange(0, 100_000), default=0, show_default=True,
              help="Runs differing only in gains, payloads, noise levels, wrenches or seed simulated "
                   "together (0 = automatic: one chunk per worker, at most 256 runs; smaller = less lost "
                   "if the sweep is killed before --resume; 1 = never).")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar.")
def sweep(sweep_file, out, workers, scheduler, resume, batch, quiet):
    """Run a parameter sweep / Monte Carlo over a scenario.

    \b
    Examples:
      armtrack sweep scenarios/sweep_seed002_gains.toml --out sweeps/gains --workers 2
      armtrack sweep sweep.toml --out sweeps/s --scheduler tcp://127.0.0.1:8786
      armtrack sweep sweep.toml --out sweeps/s --resume      # after an interruption

    Dask workers for sweeps: one thread each, profiler off (see
    armtrack.experiments.sweep.DASK_WORKER_CONFIG), e.g.
    DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False dask worker tcp://HOST:8786 --nthreads 1
    """
    from armtrack.experiments.sweep import load_sweep, run_sweep, start_engine
    from armtrack.experiments.sweep_report import write_sweep_report

    # The workers start first and import while the sweep file is read and checked.
    with start_engine(workers=workers, scheduler=scheduler) as engine:
        hint = engine.advice()
        if hint and not quiet:
            click.echo(f"note: {hint}", err=True)
        spec = load_sweep(sweep_file)
        prog, _ = _progress_factory(quiet)
        if prog is None:
            rows = run_sweep(spec, out, resume=resume, batch=batch, engine=engine)
        else:
            with prog:
                task = prog.add_task("sweep", total=1.0)
                rows = run_sweep(spec, out, resume=resume, batch=batch, engine=engine,
                                 progress=lambda d, t, txt="": prog.update(task, completed=d / max(t, 1),
                                                                           description=txt))
    write_sweep_report(out, spec, rows)
    failed = sum(r["status"] != "done" for r in rows)
    click.echo(f"{len(rows)} runs ({failed} failed): {Path(out) / 'results.csv'}, {Path(out) / 'report.html'}")


COMMANDS = [reproduce, run, compare, sweep]
