"""Stirred-tank runs side by side (Derksen 2020, §5.3): a table of their steady-state means and
the paper's figures over all of them (warpfib.plot.plot_tank: Figs. 9, 11-14).

    python tools/tank_study.py runs/tank_l4_s5 runs/tank_l4_s50 ... --out runs/tank_study
    python tools/tank_study.py runs/tank_* --from-revolution 20

Steady means are over the output rows from --from-revolution on [each run's second half].
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

from warpfib import tank
from warpfib.plot import plot_tank


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", help="tank run directories (series.h5 with power numbers)")
    parser.add_argument("--out", default="runs/tank_study", help="folder for the figures")
    parser.add_argument("--from-revolution", type=float, default=None, help="start of the steady averages")
    args = parser.parse_args(argv)
    runs = [tank.TankRun.load(path) for path in args.runs]
    print("run                      l/d    sigma   revs   <z>/H  <dw>/d  Po_fluid Po_solids  Po")
    for r in runs:
        rows = r.steady(args.from_revolution)
        po = tank.mean_power_numbers(r, rows)
        height = tank.mean_height(r)[rows].mean() if r.position is not None else float("nan")
        bend = tank.mean_deflection(r)[rows].mean() if r.delta_w is not None else float("nan")
        aspect = r.aspect or float("nan")
        sigma = r.sigma or float("nan")
        print(f"{r.name:<24} {aspect:4.3g} {sigma:8.3g} {r.revolutions[-1]:6.1f} {height:7.3f} {bend:7.3f} "
              f"{po['fluid']:8.3f} {po['solids']:8.3f} {po['total']:7.3f}")  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for path in plot_tank(runs, out, args.from_revolution):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
