"""Grid convergence of the single-phase power number: Po of the same tank at three impeller
diameters D (scenes/tank_single_d8.toml, tank_single.toml, tank_single_d16.toml: D = 113, 170,
227 cells, Re = 87), its observed order and the Richardson estimate of the grid-converged Po.

    python tools/tank_grid.py runs/tank_single_d8 runs/tank_single runs/tank_single_d16 [--window 5]
                              [--json runs/tank_grid.json]

Each run's Po is its mean over the first --window revolutions of tN [5] without significant
drift (warpfib.stationary; "not stationary yet" otherwise). With three stationary runs the order
p of Po(D) = Po_inf + C D^-p comes from the three (tools/tradeoff.py `order_from`: monotone
convergence at p from 0.5 to 3, else none) and Po_inf from the two finest at that order.
"""

import argparse
import json
from pathlib import Path

from tradeoff import MAX_ORDER, MIN_ORDER, order_from

from warpfib import tank


def richardson(points: list) -> dict:
    """Observed order and limit from [(D, Po)] (sorted by D); the order None where the three do
    not converge monotonically at an order from MIN_ORDER to MAX_ORDER (then no limit)."""
    points = sorted(points)
    if len(points) < 3:
        return {"order": None, "limit": None, "why": f"{len(points)} stationary runs; the order needs 3"}
    order = order_from(points[-3:])
    if order is None:
        why = f"no monotone convergence at an order from {MIN_ORDER} to {MAX_ORDER}"
        return {"order": None, "limit": None, "why": why}
    (coarse_d, coarse), (fine_d, fine) = points[-2:]
    return {"order": order, "limit": fine + (fine - coarse) / ((fine_d / coarse_d) ** order - 1.0)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="single-phase tank run directories")
    parser.add_argument("--window", type=float, default=5.0, help="revolutions of tN averaged over [5]")
    parser.add_argument("--json", default=None, help="write the result here")
    args = parser.parse_args(argv)
    points, rows = [], []
    for path in args.runs:
        run = tank.TankRun.load(path)
        diameter = float(run.derived["impeller_diameter"])
        window = run.steady(args.window)
        row = {"run": run.name, "D": diameter, "tN": float(run.time_n[-1])}
        if window is None:
            print(f"{run.name:<22} D = {diameter:7.2f}  tN = {row['tN']:6.1f}  not stationary yet")
        else:
            po = tank.mean_power_numbers(run, window.rows)["total"]
            row |= {"window": [window.start, window.end], "Po": po}
            points.append((diameter, po))
            print(f"{run.name:<22} D = {diameter:7.2f}  tN = {row['tN']:6.1f}  Po = {po:.4f} over {window.describe()}")
        rows.append(row)
    result = richardson(points)
    if result["order"] is None:
        print(f"Richardson: {result['why']}")
    else:
        finest = max(points)[1]
        print(
            f"Richardson: observed order {result['order']:.3g}, grid-converged Po ≈ {result['limit']:.4f} "
            f"(finest grid {100 * (finest / result['limit'] - 1):+.2g} % from it)"
        )
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": rows, "richardson": result}, indent=1))
        print(f"wrote {args.json}")
    return rows, result


if __name__ == "__main__":
    main()
