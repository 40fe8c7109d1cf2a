"""Stirred-tank runs side by side (Derksen 2020, §5.3): a table of their steady-state means and
the paper's figures over all of them (warpfib.plot.plot_tank: Figs. 9, 11-14), with the
paper's trends beside them.

    python tools/tank_study.py runs/tank_l4_d8_s5 runs/tank_l4_d8_s50 ... --out runs/tank_study
    python tools/tank_study.py runs/tank_* --start 100 --window 25

Time is tN (steps x N). The steady means are over --window revolutions [25] of tN: from tN =
--start if given, else from the first tN from which <z_p>/H and <dw>/d (Po in a single-phase
tank) show no significant drift over the window (warpfib.stationary: the slope through 5 block
means within 2 of its standard errors of zero). A run without such a window is listed as "not
stationary yet" and left out of the averaged figures. --json writes the table.
"""

import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

from warpfib import stationary, tank
from warpfib.plot import plot_tank

COLUMNS = ("<z_p>/H", "<dw>/d", "Po_fluid", "Po_solids", "Po_total")


def summary(run: tank.TankRun, length: float, start: float | None) -> dict:
    """One run's row: its case, how far it ran, its steady window (or None) and the means over it."""
    window = run.steady(length, start)
    last = stationary.window_at(run.time_n, max(0.0, run.time_n[-1] - 1.0), min(1.0, run.time_n[-1]))
    row = {
        "run": run.name,
        "aspect": run.aspect,
        "sigma": run.sigma,
        "tN": float(run.time_n[-1]),
        "window": None if window is None else [window.start, window.end],
        "last_revolution": tank.steady_means(run, last),
    }
    return row | (tank.steady_means(run, window) if window is not None else {})


def table(rows, length: float) -> list:
    """The table's lines, one a run."""
    lines = [
        f"{'run':<24} {'l/d':>4} {'sigma':>6} {'tN':>7}  {'steady window (tN)':<20}"
        + "".join(f"{c:>10}" for c in COLUMNS)
    ]
    for r in rows:
        aspect = f"{r['aspect']:.3g}" if r["aspect"] else "-"
        sigma = f"{r['sigma']:.3g}" if r["sigma"] else "-"
        head = f"{r['run']:<24} {aspect:>4} {sigma:>6} {r['tN']:7.1f}  "
        if r["window"] is None:
            lines.append(head + f"not stationary yet (no {length:g}-revolution window without drift)")
        else:
            lines.append(head + f"{r['window'][0]:7.1f} to {r['window'][1]:7.1f}  " + _means(r))
        lines.append(f"{'':<24} {'':>4} {'':>6} {'':>7}  {'the last revolution':<20}" + _means(r["last_revolution"]))
    return lines


def _means(means: dict) -> str:
    return "".join(f"{means[c]:10.4f}" if not math.isnan(means[c]) else f"{'-':>10}" for c in COLUMNS)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="tank run directories (series.h5 with power numbers)")
    parser.add_argument("--out", default="runs/tank_study", help="folder for the figures")
    parser.add_argument("--window", type=float, default=tank.WINDOW_REVOLUTIONS, help="revolutions averaged over [25]")
    parser.add_argument("--start", type=float, default=None, help="tN the window starts at [detected]")
    parser.add_argument("--json", default=None, help="write the table here")
    args = parser.parse_args(argv)
    runs = [tank.TankRun.load(path) for path in args.runs]
    rows = [summary(r, args.window, args.start) for r in runs]
    print("\n".join(table(rows, args.window)))
    for trend in tank.PAPER_TRENDS.values():
        print(trend)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for path in plot_tank(runs, out, args.start, args.window):
        print(f"wrote {path}")
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": rows}, indent=1))
        print(f"wrote {args.json}")
    return rows


if __name__ == "__main__":
    main()
