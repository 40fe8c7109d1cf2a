"""Command line: `warpfib run SCENE`, `resume RUN_DIR`, `check SCENE`, `plot RUN_DIR`, `demo`."""

import argparse
import sys


def _demo(args) -> int:
    from warpfib.demo import channel

    steps, error = channel(args.device, args.tau, args.collision, args.storage, args.height)
    print(f"steady after {steps} steps: max error of the velocity profile {100 * error:.4f} % of u_max")
    return 0


def _format(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, tuple):
        return ", ".join(map(_format, value))
    return str(value)


class _BadScene(Exception):
    """A scene that cannot be run; the message is already printed."""


def _load_scene(path, device=None, out=None, steps=None):
    """The scene and its pre-flight plan (warpfib.preflight), or one line on stderr and _BadScene."""
    from warpfib.preflight import preflight
    from warpfib.scene import Scene

    try:
        scene = Scene.load(path)
        scene.lattice_config()  # the lattice's own checks, in case a scene slips past the scene's
        plan = preflight(scene, device, out, steps)
    except OSError as err:
        print(f"warpfib: {path}: cannot read the scene file ({err.strerror})", file=sys.stderr)
        raise _BadScene from err
    except ValueError as err:
        print(f"warpfib: {path}: {err}", file=sys.stderr)
        raise _BadScene from err
    return scene, plan


def _check(args) -> int:
    import warp as wp

    from warpfib import prediction

    scene, plan = _load_scene(args.scene, args.device)
    print(f"scene {scene.name} ({args.scene}), lattice units unless marked _m or _s:")
    for key, value in scene.derived().items():
        print(f"  {key:<18} {_format(value)}")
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


def _run(args) -> int:
    from warpfib.run import run

    scene, _ = _load_scene(args.scene, args.device, args.out, args.steps)
    for warning in scene.warnings():
        print(f"warning: {warning}")
    return _guarded(args.scene, lambda: run(scene, args.device, args.out, args.steps, progress=not args.quiet))


def _resume(args) -> int:
    from warpfib.io.checkpoint import CheckpointError
    from warpfib.run import resume

    try:
        return _guarded(args.run_dir, lambda: resume(args.run_dir, args.device, args.steps, progress=not args.quiet))
    except CheckpointError as err:
        print(f"warpfib: cannot resume: {err}", file=sys.stderr)
        return 2


def _guarded(what, job) -> int:
    """Exit status of a run: 130 after Ctrl-C / SIGTERM (checkpoint written), 3 if it diverged."""
    from warpfib.run import Interrupted

    try:
        job()
    except Interrupted:
        return 130
    except FloatingPointError as err:
        print(f"warpfib: {what}: the run diverged: {err}", file=sys.stderr)
        return 3
    return 0


def _plot(args) -> int:
    from warpfib.plot import plot_run

    for path in plot_run(args.run_dir):
        print(f"wrote {path}")
    return 0


def _stepping_options(parser, func, device_help):
    parser.add_argument("--device", default=None, help=device_help)
    parser.add_argument("--steps", type=int, default=None, help="total steps to reach [the scene's run.steps]")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=func)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="warpfib", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="body-force channel against the analytic parabola")
    demo.add_argument("--device", default=None, help="Warp device, e.g. cpu or cuda:0 (default: Warp's preferred)")
    demo.add_argument("--tau", type=float, default=0.8, help="relaxation time, > 0.5")
    demo.add_argument("--collision", choices=("trt", "bgk"), default="trt")
    demo.add_argument("--storage", choices=("fp32", "fp16"), default="fp32")
    demo.add_argument("--height", type=int, default=16, help="cells between the walls, >= 3")
    demo.set_defaults(func=_demo)
    check = sub.add_parser("check", help="validate a scene, print its lattice parameters and warnings")
    check.add_argument("scene", help="scene file (TOML)")
    check.add_argument("--device", default=None, help="Warp device to estimate the memory for [Warp's preferred]")
    check.set_defaults(func=_check)
    run = sub.add_parser("run", help="run a scene into a run directory (series, playback, checkpoints)")
    run.add_argument("scene", help="scene file (TOML)")
    run.add_argument("--out", default=None, help="run directory [the scene's output.dir]")
    _stepping_options(run, _run, "Warp device, e.g. cpu or cuda:0")
    resume = sub.add_parser("resume", help="continue a run directory from its checkpoint")
    resume.add_argument("run_dir", help="run directory (holds checkpoint.h5)")
    _stepping_options(resume, _resume, "Warp device (bit-identical continuation needs the same one)")
    plot = sub.add_parser("plot", help="PNG plots of a run's series")
    plot.add_argument("run_dir", help="run directory (holds series.h5)")
    plot.set_defaults(func=_plot)
    args = parser.parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    try:
        return args.func(args)
    except _BadScene:
        return 2
    except ValueError as err:
        print(f"warpfib: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
