"""Impacts of a cylinder and a plate, no fluid: how close the true surfaces come.

    python tools/contact_impacts.py [--device cpu] [--cylinders 6:2 12:4] [--gamma 1.25] [--speeds 0.134 0.25] [--json out.json]

Runs the impact of tests/test_contacts.py (`impact`: a free cylinder end-on or rim-first (45
degrees) onto a fixed plate, pushed by a constant force, or struck at rest by a plate moving at
the speed) for each cylinder d:aspect and closing speed, and prints the smallest distance of
the cylinder's true-surface points above the plate (< 0: they overlap by that much) and how
many steps searched. The contact test asserts > 0 for d = 6, aspect 2 up to the closing speed
`warpfib check` allows; heavier cylinders press their few rim markers harder.
"""

import argparse
import json
import math
import sys
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_contacts import impact  # the harness the contact test asserts on


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--cylinders", nargs="+", default=["6:2", "12:4"], help="d:aspect, cells")
    parser.add_argument("--gamma", type=float, default=1.25)
    parser.add_argument("--speeds", nargs="+", type=float, default=[0.134, 0.25], help="closing speeds, cells a step")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    wp.config.quiet = True
    rows = []
    print(f"{'d':>4s} {'l/d':>4s} {'speed':>6s} {'impact':>9s} {'striker':>8s} {'smallest':>9s} {'searches':>9s}")
    for spec in args.cylinders:
        d, aspect = (float(v) for v in spec.split(":"))
        for speed in args.speeds:
            for name, tilt in (("end-on", 0.0), ("rim-first", 0.25 * math.pi)):
                for striker in ("cylinder", "plate"):
                    distances, scene = impact(
                        args.device, tilt, speed, striker, d=d, length=aspect * d, gamma=args.gamma
                    )
                    row = {
                        "d": d,
                        "aspect": aspect,
                        "gamma": args.gamma,
                        "speed": speed,
                        "impact": name,
                        "striker": striker,
                        "smallest_distance": float(distances.min()),
                        "searches": scene.searches,
                        "steps": len(distances),
                    }
                    rows.append(row)
                    print(
                        f"{d:4g} {aspect:4g} {speed:6.3f} {name:>9s} {striker:>8s} {row['smallest_distance']:9.3f} "
                        f"{scene.searches:4d}/{len(distances):<4d}"
                    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"tool": "contact_impacts", "device": args.device, "rows": rows}, fh, indent=2)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
