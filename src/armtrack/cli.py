"""The ``armtrack`` command line.

Every failure that is the user's input prints one line naming the file, the
field and what was expected, and exits with status 2 -- never a traceback.
"""

from __future__ import annotations

import sys

import click
import numpy as np

from armtrack import __version__
from armtrack.errors import ArmtrackError

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}
# Commands whose positional values are numbers: "-1.57" is a value, not an option.
NUMBERS = {**CONTEXT, "ignore_unknown_options": True}


#: Exit status of an unexpected internal error (BSD ``EX_SOFTWARE``); 2 is bad input.
EXIT_INTERNAL = 70


def _os_error_line(e: OSError) -> str:
    from armtrack.errors import _short

    where = f"{_short(e.filename)}: " if e.filename else ""
    return f"{where}{e.strerror or e}"


def _crash_report(e: BaseException, argv) -> str:
    """Write the full traceback of an unexpected error to a file; return its path."""
    import os
    import platform
    import tempfile
    import time
    import traceback

    text = (f"armtrack {__version__} internal error\n"
            f"command: armtrack {' '.join(argv)}\n"
            f"python {sys.version.split()[0]}, numpy {np.__version__}, {platform.platform()}\n"
            f"time: {time.strftime('%Y-%m-%d %H:%M:%S')}\n\n"
            + "".join(traceback.format_exception(e)))
    fd, path = tempfile.mkstemp(prefix=f"armtrack-crash-{time.strftime('%Y%m%d-%H%M%S')}-", suffix=".txt")
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)
    return path


class ArmtrackGroup(click.Group):
    """Click group at the CLI boundary.

    An armtrack error (bad input) and an operating-system error on a user's
    path print one line and exit with status 2.  Anything else is a bug: one
    line saying where the full report was written, exit status
    :data:`EXIT_INTERNAL`; ``armtrack --debug ...`` shows the traceback instead.
    """

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except ArmtrackError as e:
            click.echo(f"armtrack: error: {e}", err=True)
            ctx.exit(2)
        except (click.exceptions.Exit, click.ClickException, click.Abort):
            raise
        except BrokenPipeError:
            # The reader went away (`armtrack ... | head`): stop quietly, as a Unix tool does.
            import os
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            ctx.exit(1)
        except OSError as e:
            if ctx.params.get("debug"):
                raise
            click.echo(f"armtrack: error: {_os_error_line(e)}", err=True)
            ctx.exit(2)
        except Exception as e:
            if ctx.params.get("debug"):
                raise
            try:
                where = f"the full report is in {_crash_report(e, sys.argv[1:])}"
            except OSError:
                where = "no report could be written"
            msg = str(e).splitlines()[0][:300] if str(e) else ""
            click.echo(f"armtrack: internal error: {type(e).__name__}{': ' + msg if msg else ''} "
                       f"(a bug in armtrack; {where}; 'armtrack --debug ...' shows the traceback)", err=True)
            ctx.exit(EXIT_INTERNAL)


@click.group(cls=ArmtrackGroup, context_settings=CONTEXT)
@click.version_option(__version__, "-V", "--version", prog_name="armtrack")
@click.option("--debug", is_flag=True, help="Show the full traceback of an unexpected error.")
def cli(debug):
    """armtrack: trajectory tracking for serial manipulators.

    \b
    Examples:
      armtrack models
      armtrack fk ur5 0 -1.57 1.57 0 0 0
      armtrack fk elbow3 30 20 10 --deg
      armtrack ik elbow3 0.5 0.3 0.9
      armtrack ik ur5 0.4 0.1 0.5 3.14159 0 0
    """


def _model(name):
    from armtrack.robot.io import get_model
    return get_model(name)


@cli.command(context_settings=CONTEXT)
def models():
    """List the model zoo with each model's DOF, convention and source.

    \b
    Example:
      armtrack models
    """
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from armtrack.robot.io import load_zoo, zoo_names

    t = Table(title="armtrack model zoo")
    for c in ("name", "DOF", "convention", "dynamics", "source"):
        t.add_column(c, overflow="fold")
    for n in zoo_names():
        r = load_zoo(n)
        dyn = r.closed_form.kind if r.closed_form else ("rigid body" if r.has_inertia else "none")
        t.add_row(n, str(r.n), r.convention.upper(), dyn, escape(r.source))
    Console(width=140).print(t)


def _fmt_pose(T):
    from armtrack.robot.kinematics import rpy_from_R
    rpy = rpy_from_R(T[:3, :3])
    lines = [f"position [m]      : {T[0, 3]: .9f} {T[1, 3]: .9f} {T[2, 3]: .9f}",
             f"rpy [rad] (ZYX)   : {rpy[0]: .9f} {rpy[1]: .9f} {rpy[2]: .9f}",
             f"rpy [deg] (ZYX)   : {np.degrees(rpy[0]): .6f} {np.degrees(rpy[1]): .6f} {np.degrees(rpy[2]): .6f}",
             "T =",
             np.array2string(T, precision=9, suppress_small=True, floatmode="fixed")]
    return "\n".join(lines)


@cli.command(context_settings=NUMBERS)
@click.argument("model")
@click.argument("q", nargs=-1, type=float, required=True)
@click.option("--deg", is_flag=True, help="Joint angles are in degrees (revolute joints).")
def fk(model, q, deg):
    """Print the tool pose of MODEL at joint values Q (rad or m).

    \b
    Examples:
      armtrack fk ur5 0 -1.5708 1.5708 0 0 0
      armtrack fk elbow3 30 20 10 --deg
    """
    from armtrack.errors import InputError
    from armtrack.robot.kinematics import fkine

    robot = _model(model)
    if len(q) != robot.n:
        raise InputError(f"expected {robot.n} joint values for {robot.name}, got {len(q)}", path="q")
    qv = np.array(q, float)
    if deg:
        qv = np.where(robot.prismatic, qv, np.radians(qv))
    if not np.all(np.isfinite(qv)):
        raise InputError("joint values must be finite", path="q")
    if not robot.within_limits(qv):
        click.echo("warning: configuration is outside the joint limits", err=True)
    click.echo(_fmt_pose(fkine(robot, qv)))


@cli.command(context_settings=NUMBERS)
@click.argument("model")
@click.argument("pose", nargs=-1, type=float, required=True)
@click.option("--deg", is_flag=True, help="Angles (roll pitch yaw in, solutions out) in degrees.")
@click.option("--seed", default=0, show_default=True, help="Seed of the random restarts (numerical IK).")
@click.option("--starts", default=200, show_default=True, help="Random starts used to find distinct solutions.")
def ik(model, pose, deg, seed, starts):
    """Print every IK solution of MODEL for the target POSE with its residual.

    POSE is x y z (position only) or x y z roll pitch yaw (ZYX, rad unless --deg).
    Closed-form branches are used where the model has them (planar2, elbow3);
    otherwise numerical IK from many random starts, keeping the distinct
    converged solutions.

    \b
    Examples:
      armtrack ik elbow3 0.5 0.3 0.9
      armtrack ik ur5 0.4 0.1 0.5 180 0 0 --deg
    """
    from armtrack.errors import InputError
    from armtrack.robot import ik as IK
    from armtrack.robot.kinematics import R_from_rpy

    robot = _model(model)
    if len(pose) not in (3, 6):
        raise InputError(f"expected 3 (x y z) or 6 (x y z roll pitch yaw) values, got {len(pose)}", path="pose")
    v = np.array(pose, float)
    if not np.all(np.isfinite(v)):
        raise InputError("pose values must be finite", path="pose")
    rows = []
    try:
        if len(v) == 6:
            raise InputError("full pose")
        res = IK.ik_analytic(robot, v[:3])
        for k in range(res.q.shape[0]):
            how = "closed form" if res.residual[k] < 1e-9 else "closed form, unreachable"
            rows.append((res.q[k], res.residual[k], bool(res.success[k]), how))
    except InputError:
        if len(v) == 6:
            T = np.eye(4)
            rpy = np.radians(v[3:]) if deg else v[3:]
            T[:3, :3] = R_from_rpy(rpy)
            T[:3, 3] = v[:3]
        else:
            T = np.eye(4)
            T[:3, 3] = v[:3]
        rng = np.random.default_rng(seed)
        q0 = robot.random_q(rng, starts)
        Ts = np.broadcast_to(T, (starts, 4, 4))
        res = IK.ik_lm(robot, Ts if len(v) == 6 else Ts[:, :3, 3], q0=q0, restarts=0, rng=rng)
        sols = []
        for k in np.flatnonzero(res.success):
            qk = res.q[k]
            if not any(np.max(np.abs(IK._wrap(qk - s))) < 1e-6 for s in sols):
                sols.append(qk)
        for s in sols:
            w = IK._wrap(s)
            if robot.within_limits(w):
                s = np.where(robot.prismatic, s, w)
            i = next(k for k in np.flatnonzero(res.success) if np.max(np.abs(IK._wrap(res.q[k] - s))) < 1e-6)
            rows.append((s, res.residual[i], True, "numerical"))
        if not rows:
            i = int(np.argmin(res.residual))
            rows.append((res.q[i], res.residual[i], False, "numerical (best)"))
    ok = [r for r in rows if r[2]]
    click.echo(f"{robot.name}: {len(ok)} solution(s)" + ("" if ok else " -- target not reachable within limits"))
    for k, (q, r, good, how) in enumerate(rows):
        qq = np.where(robot.prismatic, q, np.degrees(q)) if deg else q
        qs = " ".join(f"{x: .6f}" for x in qq)
        if good:
            status = "valid"
        elif r < 1e-9:
            bad = [i + 1 for i in range(robot.n)
                   if not (robot.qlim[0, i] <= q[i] <= robot.qlim[1, i])]
            status = "outside limits of joint " + ",".join(map(str, bad))
        else:
            status = "INVALID"
        click.echo(f"  [{k}] q = {qs}   residual = {r:.3e}   {status}   ({how})")
    if not ok:
        sys.exit(1)


@cli.command(context_settings=CONTEXT)
@click.option("--format", "fmt", type=click.Choice(["text", "markdown"]), default="text", show_default=True,
              help="text: tables for the terminal; markdown: the README's schema section.")
def schema(fmt):
    """Print every scenario-file section and field: type, unit, default, valid names.

    Generated from the code that checks scenario files; every valid name
    (controllers, estimators, integrators, resamplers, disturbances,
    references, targets, plants) is read from its registry.  A second
    table lists the parameters of each registered name (* marks a gain).

    \b
    Examples:
      armtrack schema
      armtrack schema --format markdown
    """
    from armtrack.experiments import schema_doc

    if fmt == "markdown":
        click.echo(schema_doc.markdown(), nl=False)
        return
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console(width=160)
    for title, header, rows in (("scenario fields", schema_doc.FIELD_HEADER, schema_doc.field_rows()),
                                ("parameters by type", schema_doc.PARAMETER_HEADER, schema_doc.parameter_rows())):
        t = Table(title=title)
        for c in header:
            t.add_column(c, overflow="fold")
        for r in rows:
            t.add_row(*(escape(str(c)) for c in r))
        console.print(t)


# Commands defined next to the code they drive.  Each module exposes
# ``COMMANDS``, a list of click commands; a module that is not there yet is
# skipped, so the CLI grows with the package without one file owning it all.
_COMMAND_MODULES = (
    "armtrack.verify.commands",
    "armtrack.export.commands",
    "armtrack.report.commands",
    "armtrack.experiments.commands",
    "armtrack.experiments.identify_commands",
)


def _register_commands():
    import importlib

    for mod in _COMMAND_MODULES:
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name == mod:
                continue
            raise
        for cmd in getattr(m, "COMMANDS", ()):
            cli.add_command(cmd)


_register_commands()


def main(argv=None):
    """Console-script entry point."""
    try:
        cli.main(args=argv, prog_name="armtrack", standalone_mode=True)
    except ArmtrackError as e:  # errors raised outside a command's invoke
        click.echo(f"armtrack: error: {e}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
