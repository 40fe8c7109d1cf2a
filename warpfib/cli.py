"""Command line: `warpfib demo` (lattice check on a channel)."""

import argparse
import sys


def _demo(args) -> int:
    from warpfib.demo import channel

    steps, error = channel(args.device, args.tau, args.collision, args.storage, args.height)
    print(f"steady after {steps} steps: max error of the velocity profile {100 * error:.4f} % of u_max")
    return 0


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
    args = parser.parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    try:
        return args.func(args)
    except ValueError as err:
        print(f"warpfib: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
