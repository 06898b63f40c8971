"""CLI command ``armtrack identify`` (registered by :mod:`armtrack.cli`)."""

from __future__ import annotations

import click

__all__ = ["COMMANDS"]

CONTEXT = {"help_option_names": ["-h", "--help"]}


@click.command(context_settings=CONTEXT)
@click.argument("scenario", type=click.Path(dir_okay=False))
@click.option("--out", "out", type=click.Path(file_okay=False), required=True,
              help="Output folder: identified.toml, results.json, report.html.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar.")
def identify(scenario, out, quiet):
    """Identify a robot's dynamics in a simulated experiment (SCENARIO: an identification TOML).

    Excites the arm with an optimised Fourier trajectory in closed loop, fits
    base and physically consistent parameters to noisy joint and torque
    measurements, validates on a held-out trajectory and writes the
    identified model as a zoo-format TOML.
    """
    from armtrack.experiments.identify import load_identify_spec, run_identification
    spec = load_identify_spec(scenario)
    if quiet:
        res = run_identification(spec, out)
    else:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                      TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn()) as bar:
            task = bar.add_task("identify", total=1.0)
            res = run_identification(spec, out, progress=lambda done, total, text="": bar.update(
                task, completed=done / max(total, 1e-12), description=f"identify: {text}"[:60]))
    rm = res["heldout_torque_rmse_Nm"]
    click.echo(f"{res['n_base']} base parameters; condition number {res['condition_number']['stacked_weighted']:.1f}; "
               f"held-out torque RMSE (N m): identified {max(rm['identified']):.3f}, "
               f"prior model {max(rm['prior (CAD) model']):.3f} (worst joint)")
    click.echo(f"wrote {out}/identified.toml, results.json, report.html")


COMMANDS = [identify]
