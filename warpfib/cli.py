"""Command line: `warpfib run SCENE`, `resume RUN_DIR`, `check SCENE`, `bed SCENE`, `plot RUN_DIR`, `demo`;
`warpfib --version`. `check` runs the pre-flight `run` runs (warpfib.preflight): it refuses what
`run` refuses, in the same line.

Under mpiexec, `run` and `resume` run over all the processes it started (warpfib.parallel); a
process that fails prints why and ends the job with its exit status.

Exit status: 0 done; 2 bad input (scene, options, run directory, device), a run directory
another run or resume is writing, or a file that cannot be written before the run starts, with
one line saying what and nothing changed; 3 the run stopped on its way (diverged, or a file
could not be written: the last checkpoint is kept); 4 `bed` ran its budget of steps and the bed
is not at rest yet (call it again: it continues); 130 stopped by Ctrl-C or SIGTERM (while a run
steps, after writing a checkpoint).
"""

import argparse
import shlex
import sys

from warpfib.stop import EXIT_STATUS as STOPPED
from warpfib.stop import StopRequest

BAD_INPUT, FAILED, NOT_SETTLED = 2, 3, 4


def _demo(args) -> int:
    from warpfib.demo import channel
    from warpfib.preflight import device_named

    steps, error = channel(device_named(args.device), args.tau, args.collision, args.storage, args.height)
    print(f"steady after {steps} steps: max error of the velocity profile {100 * error:.4f} % of u_max")
    return 0


def _format(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, tuple):
        return ", ".join(map(_format, value))
    return str(value)


def _load_scene(path, assignments=()):
    """The scene at `path`, with `--set table.key=value` assignments applied to its text;
    ValueError (one line naming the key) if it is not a valid scene."""
    from warpfib.scene import Scene

    try:
        scene = Scene.load(path, assignments or ())
        scene.lattice_config()  # the lattice's own checks, in case a scene slips past the scene's
    except OSError as err:
        raise ValueError(f"{path}: cannot read the scene file ({err.strerror})") from None
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None
    return scene


def _preflight(path, scene, device=None, out=None, steps=None, processes=1):
    """The pre-flight plan (warpfib.preflight) of a run of `scene`, read from `path`, over
    `processes` slabs; ValueError (one line naming the key) if it cannot be run."""
    from warpfib.preflight import preflight

    try:
        return preflight(scene, device, out, steps, processes)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def _check(args) -> int:
    import warp as wp

    from warpfib import prediction

    scene = _load_scene(args.scene, args.set)
    if args.from_bed:
        scene = _on_bed(scene, args.from_bed)
    plan = _preflight(args.scene, scene, args.device, processes=args.processes)
    derived = scene.derived()
    marked = " (the keys ending in _m and _s are SI)" if scene.units is not None else ""
    print(f"scene {scene.name} ({args.scene}), lattice units{marked}:")
    width = max(map(len, derived))
    for key, value in derived.items():
        print(f"  {key:<{width}}  {_format(value)}")
    basis = ", ".join(f"{name} {speed:.3g}" for name, speed in scene.speeds().items()) or "nothing is driven"
    print(f"Mach estimate {scene.mach():.3g} (fastest of: {basis})")
    print(plan.summary())
    for line in prediction.lines(scene, wp.get_device(plan.device).name):
        print(line)
    warnings = scene.warnings()
    for warning in warnings:
        print(f"warning: {warning}")
    if not warnings:
        print("no warnings")
    return 0


def _run(args, stop) -> int:
    from warpfib.run import ALONE, run

    team = args.team or ALONE
    scene = _load_scene(args.scene, args.set)
    if args.from_bed:
        scene = _on_bed(scene, args.from_bed, say=team.root)
    _preflight(args.scene, scene, team.device(args.device), args.out, args.steps, team.size)
    for warning in scene.warnings() if team.root else ():
        print(f"warning: {warning}")
    run(
        scene,
        args.device,
        args.out,
        args.steps,
        progress=not args.quiet,
        overwrite=args.overwrite,
        stop=stop,
        team=team,
    )
    return 0


def _on_bed(scene, bed, say=True):
    """The scene with the poses of a settled bed (warpfib.bed), said in one line (in place of the
    warnings of particles in contact, which a bed is at rest); a bed that does not fit is a bad scene."""
    from warpfib.bed import on_bed

    try:
        placed = on_bed(scene, bed)
    except ValueError as err:  # CheckpointError and SceneError alike
        raise ValueError(f"--from-bed {bed}: {err}") from None
    if say:
        print(
            f"start: the settled bed {bed} ({placed.particles.count} particles, touching each other and the walls at rest)"
        )
    return placed


def _bed(args, stop) -> int:
    """Exit status NOT_SETTLED if the bed has not come to rest within this call's budget (a call
    again continues it)."""
    from warpfib.bed import bed_scene, settle
    from warpfib.run import Interrupted

    scene = _load_scene(args.scene, args.set)
    _preflight(args.scene, bed_scene(scene), args.device, args.out, args.steps)  # the bed runs without the impeller
    again = shlex.join(["warpfib", "bed", args.scene, "--out", args.out, *(f"--set={a}" for a in args.set or ())])
    try:
        rest = settle(scene, args.out, args.device, args.steps, not args.quiet, stop)
    except Interrupted:
        print(f"the bed goes on from its checkpoint with: {again}")
        raise
    state = "at rest" if rest.holds else "not at rest"
    print(f"{args.out}: the bed is {state} at step {rest.step}:")
    for line in rest.lines():
        print(line)
    if rest.holds:
        return 0
    print(
        f"warpfib: {args.out}: the bed is not at rest yet; call again to settle it further from step {rest.step}: "
        f"{again}",
        file=sys.stderr,
    )
    return NOT_SETTLED


def _resume(args, stop) -> int:
    from warpfib.run import ALONE, resume

    resume(args.run_dir, args.device, args.steps, progress=not args.quiet, stop=stop, team=args.team or ALONE)
    return 0


def _stepping(job):
    """A run or resume: signals become a stop request for its whole duration; the exit status
    follows how it ended."""

    def stepping(args) -> int:
        from warpfib.io.atomic import OutputError
        from warpfib.run import Interrupted

        with StopRequest() as stop:
            try:
                status = job(args, stop)
            except Interrupted:
                return STOPPED
            except OutputError as err:
                where = "before it started" if err.step is None else f"at step {err.step}"
                kept = "" if err.checkpoint is None else f"; its last checkpoint is step {err.checkpoint}"
                print(f"warpfib: {err}; the run stopped {where}{kept}", file=sys.stderr)
                return BAD_INPUT if err.step is None else FAILED
            except FloatingPointError as err:
                print(f"warpfib: the run diverged: {err}", file=sys.stderr)
                return FAILED
            return STOPPED if stop.requested else status

    return stepping


def _plot(args) -> int:
    from warpfib.plot import plot_run

    for path in plot_run(args.run_dir, args.start, args.window, args.times):
        print(f"wrote {path}")
    return 0


def _stepping_options(parser, job, device_help, steps_help):
    parser.add_argument("--device", default=None, help=device_help)
    parser.add_argument("--steps", type=int, default=None, help=steps_help)
    parser.add_argument("--quiet", action="store_true", help="no progress bar: only the result lines [off]")
    parser.set_defaults(func=_stepping(job))


def _setting_option(parser):
    parser.add_argument(
        "--set",
        action="append",
        metavar="TABLE.KEY=VALUE",
        help="set one scene key (TOML value), e.g. --set groups.sigma=15; repeatable [none]",
    )


def _from_bed_option(parser, what):
    parser.add_argument(
        "--from-bed",
        default=None,
        metavar="BED",
        help=f"{what} from the particle poses of a settled "
        "bed (a `warpfib bed` directory at rest, or a checkpoint) [the scene's placement]",
    )


def _parser() -> tuple:
    """The command line's parser and its subcommands' parsers by name. Every option's help ends
    with its default in brackets."""
    from importlib.metadata import version

    from warpfib.tank import WINDOW_REVOLUTIONS

    parser = argparse.ArgumentParser(
        prog="warpfib", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {version('warpfib')}")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="body-force channel against the analytic parabola")
    demo.add_argument("--device", default=None, help="Warp device, e.g. cpu or cuda:0 [Warp's preferred]")
    demo.add_argument("--tau", type=float, default=0.8, help="relaxation time, > 0.5 [%(default)s]")
    demo.add_argument("--collision", choices=("trt", "bgk"), default="trt", help="collision operator [%(default)s]")
    demo.add_argument("--storage", choices=("fp32", "fp16"), default="fp32", help="population storage [%(default)s]")
    demo.add_argument("--height", type=int, default=16, help="cells between the walls, >= 3 [%(default)s]")
    demo.set_defaults(func=_demo)
    check = sub.add_parser(
        "check",
        help="validate a scene, print its lattice parameters and warnings; refuses (exit 2) what `warpfib run` refuses",
    )
    check.add_argument("scene", help="scene file (TOML)")
    check.add_argument("--device", default=None, help="Warp device to estimate the memory for [Warp's preferred]")
    check.add_argument(
        "--processes",
        type=int,
        default=1,
        help="check the scene for a run of this many processes (mpiexec -n N warpfib run) [%(default)s]",
    )
    _from_bed_option(check, "check a run started")
    _setting_option(check)
    check.set_defaults(func=_check)
    run = sub.add_parser("run", help="run a scene into a run directory (series, playback, checkpoints)")
    run.add_argument("scene", help="scene file (TOML)")
    run.add_argument(
        "--out", default=None, help="run directory [the scene's output.dir, relative to the working directory]"
    )
    run.add_argument("--overwrite", action="store_true", help="replace the run in a non-empty --out [off]")
    _stepping_options(
        run,
        _run,
        "Warp device, e.g. cpu or cuda:0 [Warp's preferred: a GPU if there is one]",
        "total steps to reach [the scene's run.steps]",
    )
    _from_bed_option(run, "start")
    _setting_option(run)
    bed = sub.add_parser(
        "bed", help="settle a tank scene's particles into a bed, without its impeller, until they rest"
    )
    bed.add_argument("scene", help="scene file (TOML)")
    bed.add_argument(
        "--out",
        required=True,
        help="bed directory (a run directory, plus bed.h5 once at rest); "
        "called again, it continues the bed there [required]",
    )
    _setting_option(bed)
    _stepping_options(
        bed,
        _bed,
        "Warp device, e.g. cpu or cuda:0 [Warp's preferred: a GPU if there is one; a continued bed: the one it ran on]",
        "steps this call runs at most [ten times the least "
        "time to rest: the tallest start's fall at the Stokes bound plus one window]",
    )
    resume = sub.add_parser("resume", help="continue a run directory from its checkpoint")
    resume.add_argument("run_dir", help="run directory (holds checkpoint.h5)")
    _stepping_options(
        resume,
        _resume,
        "Warp device [the run's own; another does not continue bit-identically]",
        "total steps to reach [the target the run was started or last resumed with]",
    )
    plot = sub.add_parser("plot", help="PNG plots of a run's series (also while it runs)")
    plot.add_argument("run_dir", help="run directory (holds series.h5)")
    plot.add_argument(
        "--start",
        type=float,
        default=None,
        help="tank runs: tN the steady window starts at [the first "
        "without drift of <z_p>/H and <dw>/d, Po without particles (warpfib.tank)]",
    )
    plot.add_argument(
        "--window",
        type=float,
        default=WINDOW_REVOLUTIONS,
        help="tank runs: revolutions of tN the steady window spans [%(default)s]",
    )
    plot.add_argument(
        "--times",
        type=float,
        nargs="+",
        default=None,
        help="runs whose fibers break: the times (tN with an impeller, else steps) of the length "
        "histograms of breakage.png, each at the row nearest it [the first, middle and last row]",
    )
    plot.set_defaults(func=_plot)
    return parser, sub.choices


def main(argv=None) -> int:
    parser, commands = _parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # the subcommand's usage, not the top level's
        commands[args.command].error(f"unrecognized arguments: {' '.join(unknown)}")
    try:
        args.team = _team(args.command)
    except (ImportError, ValueError) as err:
        print(f"warpfib: {err}", file=sys.stderr)
        return BAD_INPUT
    if args.team is None:
        return _command(args)
    try:  # one of several processes: one that fails ends them all
        status = _command(args)
    except BaseException as error:
        args.team.explain(error)
        status = FAILED
    if status not in (0, STOPPED):
        args.team.fail(status)
    return status


def _command(args) -> int:
    try:
        return args.func(args)
    except ValueError as err:  # scene, options, run directory: one line, no traceback
        print(f"warpfib: {err}", file=sys.stderr)
        return BAD_INPUT
    except OSError as err:
        print(f"warpfib: {err}", file=sys.stderr)
        return BAD_INPUT
    except KeyboardInterrupt:  # in a program calling main() (the command exits at once: warpfib.stop)
        print("warpfib: interrupted", file=sys.stderr)
        return STOPPED


def _team(command: str):
    """The Team of processes that mpiexec started for a run or resume (warpfib.parallel), None
    for one process; ValueError for another command under mpiexec."""
    from warpfib.parallel import team

    found = team()
    if found is not None and command not in ("run", "resume"):
        raise ValueError(f"{command} runs in one process; only run and resume run under mpiexec ({found.size} here)")
    return found


if __name__ == "__main__":
    sys.exit(main())
