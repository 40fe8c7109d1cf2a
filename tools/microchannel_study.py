"""Clamped fiber in micro channel flow, Derksen (2020) §5.2 and Fig. 7: tip deflection against chi.

    python tools/microchannel_study.py [--device cuda:0] [--d 16 24] [--chi 1e-4 ... 1e-1]
                                       [--length 2] [--bending rod] [--linear-below 1e-3]
                                       [--tolerance 2e-3] [--max-viscous-times 3000]
                                       [--out runs/microchannel]

Each run is scenes/microchannel.toml with the channel rebuilt at d cells per fiber diameter
(d = 0.85 W, l = 4.3 d, l = 0.6 S, L = --length x S, each rounded to whole cells; the tool
checks that d = 16, L = 2 S gives the scene file's numbers), the flow held at Re_W = U W / nu
= 0.1 and the stiffness EI of chi = rho nu U l^2 d / EI: chi varies through EI at a fixed flow
rate, as in the paper. --bending picks the fiber model (particles.bending).

Run length: the rod bends on its own time scale. A clamped fiber in the Hele-Shaw gap is
overdamped: its first mode relaxes at EI lambda^4 / (zeta l^4) (lambda^4 = 12.4, zeta the drag
per length and velocity), which grows with chi (measured at d = 4, chi = 1e-2: about 8 W^2/nu).
So the chi are run in ascending order, each starting from the previous one's final state (flow
and fiber; the steady state does not depend on where it starts), and each runs until steady:
at least --min-viscous-times W^2/nu, then in windows (doubled while the approach is slow) until
the Aitken extrapolation of the last three tip values, w + dw r/(1 - r), r the ratio of the
last two changes, moves the tip by less than --tolerance of itself, or --max-viscous-times.

Per run: the steady tip deflection |w(l/2)|/l, its remaining change (the Aitken correction),
its world component along the flow (positive: downstream), the measured superficial velocity
and the body force that held it, and the linear Euler-Bernoulli cantilever's tip under the
run's own final loads (piecewise constant): the rod departs from it by geometric nonlinearity,
the whole curve from c chi also by the flow's response to the bent shape.

Per resolution: the slope of log(w/l) against log(chi) fitted over chi <= --linear-below, the
proportional fit w/l = c chi over the same points, and the onset of nonlinearity, the chi (log-
interpolated) where w/l first departs from c chi by more than 5 % (the paper: chi ~ 1e-2).
Writes microchannel_study.json (after every run), microchannel_fig7.png (w3/l against chi,
log-log, as Fig. 7) and microchannel_series.png (w/l against t nu / W^2) to --out.
"""

import argparse
import itertools
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warpfib.bodies import quat_rotate
from warpfib.fiber import MODELS
from warpfib.scene import DEFAULT_SEGMENTS, MIN_SEGMENT_LENGTH, Scene
from warpfib.simulation import Simulation

SCENES = Path(__file__).resolve().parents[1] / "scenes"
D_OVER_W = 0.85  # s/W = d/W (§5.2)
ASPECT = 4.3  # l/d of Wexler et al.'s data set (§5.2; see scenes/microchannel.toml)
L_OVER_S = 0.60  # l/S (§5.2)
REYNOLDS_W = 0.1  # U W / nu (Table 1)
BASE = (16, 2.0)  # d and L/S of scenes/microchannel.toml
NONLINEAR = 0.05  # departure from the proportional fit that marks the nonlinear regime
SLOW = 0.8  # a window whose change is more than this fraction of the last one's doubles
DEFAULT_CHI = [float(f"{c:.3g}") for c in np.logspace(-4, -1, 10)]


@dataclass(frozen=True)
class Channel:
    """The micro channel at d cells per diameter, in whole cells: depth W, width S, length L."""

    d: int
    depth: int
    width: int
    length: int
    fiber: float
    segments: int
    velocity: float

    @classmethod
    def at(cls, d: int, length_in_s: float, nu: float) -> "Channel":
        depth = round(d / D_OVER_W)
        fiber = ASPECT * d
        width = round(fiber / L_OVER_S)
        return cls(
            d=d,
            depth=depth,
            width=width,
            length=round(length_in_s * width),
            fiber=fiber,
            segments=min(DEFAULT_SEGMENTS, int(fiber // MIN_SEGMENT_LENGTH)),
            velocity=REYNOLDS_W * nu / depth,
        )

    def lines(self) -> dict:
        """The scene lines that carry this geometry, keyed by what they set."""
        centre = ", ".join(_number(v) for v in (0.5 * self.length, 0.5 * self.depth, 0.5 * self.fiber))
        return {
            "size": f"size = [{self.length}, {self.depth}, {self.width}]",
            "velocity": f"superficial_velocity = {self.velocity:.4e}",
            "diameter": f"diameter = {self.d} ",
            "segments": f"segments = {self.segments} ",
            "position": f"position = [{centre}]",
        }


def _number(value: float) -> str:
    text = f"{value:.6g}"
    return text if "." in text else text + ".0"


def scene_for(d: int, chi: float, length_in_s: float, bending: str) -> Scene:
    base = Scene.load(SCENES / "microchannel.toml")
    nu = base.fluid.viscosity
    channel = Channel.at(d, length_in_s, nu)
    replacements = {old: channel.lines()[key] for key, old in Channel.at(*BASE, nu).lines().items()}
    replacements |= {"chi = 1e-3 ": f"chi = {chi:g} ", 'bending = "rod"': f'bending = "{bending}"'}
    text = base.text
    for old, new in replacements.items():
        if old not in text:
            raise RuntimeError(f"microchannel.toml no longer contains {old!r}; update this tool")
        text = text.replace(old, new)
    return Scene.from_text(text, name=f"microchannel_d{d}_L{length_in_s:g}S_chi{chi:g}_{bending}")


def cantilever_tip(load: np.ndarray, length: float, bending_stiffness: float) -> np.ndarray:
    """Exact Euler–Bernoulli tip deflection of a cantilever under piecewise-constant loads (n_s, 2):
    a unit load at distance xi from the clamp lifts the tip by xi^2 (3 l - xi) / (6 EI)."""
    edges = np.linspace(0.0, length, len(load) + 1)
    integral = length * edges**3 / 6.0 - edges**4 / 24.0
    return np.diff(integral) @ load / bending_stiffness


def tip(sim: Simulation) -> float:
    return float(np.linalg.norm(sim.observables()["tip_deflection"][0]))


def run_to_steady(sim: Simulation, viscous: float, args) -> dict:
    """Advance until the tip is steady (module docstring); returns the tip series and the end."""
    start = sim.steps
    window = max(1, round(viscous))  # steps in one W^2/nu
    sim.advance(round(args.min_viscous_times * viscous))
    sim.check_diverged()
    times, tips = [sim.steps - start], [tip(sim)]
    correction = np.inf
    while sim.steps - start < args.max_viscous_times * viscous:
        sim.advance(window)
        sim.check_diverged()
        times.append(sim.steps - start)
        tips.append(tip(sim))
        if len(tips) < 3:
            continue
        first, last = tips[-2] - tips[-3], tips[-1] - tips[-2]
        ratio = last / first if first != 0.0 else np.inf
        correction = last * ratio / (1.0 - ratio) if 0.0 <= ratio < 1.0 else np.inf
        if abs(last) < 1e-2 * args.tolerance * tips[-1]:  # settled to round-off
            correction = last
        if abs(correction) < args.tolerance * tips[-1]:
            break
        if ratio > SLOW:  # slow approach: longer windows, so that three span the relaxation
            window *= 2
    return {"times": times, "tips": tips, "correction": float(correction)}


def steady(sim: Simulation, series: dict, viscous: float) -> dict:
    p, row = sim.particles, sim.observables()
    load = row["bending_load"][0]
    linear = np.linalg.norm(cantilever_tip(load, p.length, p.bending_stiffness)) / p.length
    world = quat_rotate(sim.bodies.quat[0], np.concatenate([[0.0], row["tip_deflection"][0]]))
    w = series["tips"][-1]
    return {
        "tip": w,
        "tip_correction": series["correction"] / w,
        "viscous_times": series["times"][-1] / viscous,
        "downstream": float(world[sim.scene.flow.axis]),
        "tip_linear_beam": float(linear),
        "linear_beam_vs_run": float(linear / w - 1.0),
        "superficial_velocity": float(row["superficial_velocity"]),
        "velocity_error": float(row["superficial_velocity"] / sim.scene.flow.superficial_velocity - 1.0),
        "body_force": float(row["body_force"]),
        "t_visc": [t / viscous for t in series["times"]],
        "tip_series": series["tips"],
    }


def fit(rows: list, linear_below: float) -> dict:
    """Slope over chi <= linear_below, the proportional fit w/l = c chi and the nonlinear onset."""
    done = sorted((r for r in rows if "tip" in r), key=lambda r: r["chi"])
    chi = np.array([r["chi"] for r in done])
    tip = np.array([r["tip"] for r in done])
    linear = chi <= linear_below
    if linear.sum() < 2:
        return {"note": f"fewer than 2 finished runs with chi <= {linear_below:g}"}
    slope, _ = np.polyfit(np.log(chi[linear]), np.log(tip[linear]), 1)
    coefficient = float(np.exp(np.mean(np.log(tip[linear] / chi[linear]))))
    departure = tip / (coefficient * chi) - 1.0
    onset = None
    beyond = np.flatnonzero(np.abs(departure) > NONLINEAR)
    if beyond.size and beyond[0] > 0:
        i = beyond[0]
        a, b = np.abs(departure[i - 1]), np.abs(departure[i])
        fraction = (NONLINEAR - a) / (b - a)
        onset = float(np.exp(np.log(chi[i - 1]) + fraction * (np.log(chi[i]) - np.log(chi[i - 1]))))
    return {
        "slope": float(slope),
        "coefficient": coefficient,
        "linear_points": int(linear.sum()),
        "onset_chi": onset,
        "departure": dict(zip(map(float, chi), map(float, departure))),
    }


def figures(rows: list, fits: dict, out: Path):
    try:
        import matplotlib
    except ImportError:
        print("no figures: matplotlib is not installed (the JSON has every number)")
        return
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ordered = sorted(rows, key=lambda r: (r["d"], r["length_s"], r["chi"]))
    groups = itertools.groupby(ordered, key=lambda r: (r["d"], r["length_s"]))
    fig, ax = plt.subplots(figsize=(5, 4))
    for (d, length), group in groups:
        done = [r for r in group if "tip" in r]
        if not done:
            continue
        label = series_label(d, length)
        (line,) = ax.loglog([r["chi"] for r in done], [r["tip"] for r in done], "o-", label=label)
        ax.loglog([r["chi"] for r in done], [r["tip_linear_beam"] for r in done], "x:", color=line.get_color(), lw=0.8)
        f = fits[label]
        if "coefficient" in f:
            chi = np.array([done[0]["chi"], done[-1]["chi"]])
            ax.loglog(chi, f["coefficient"] * chi, "--", color=line.get_color(), lw=0.8)
            if f["onset_chi"] is not None:
                ax.axvline(f["onset_chi"], ls=":", color=line.get_color(), lw=0.8)
    ax.set_xlabel(r"$\chi = \rho\nu U\ell^2 d / EI$")
    ax.set_ylabel(r"$w_3/\ell$ (tip; x: linear beam under the same loads)")
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(out / "microchannel_fig7.png", dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for r in rows:
        if "tip_series" in r:
            ax.semilogy(r["t_visc"], r["tip_series"], lw=0.8, label=r["label"])
    ax.set_xlabel(r"$t\nu/W^2$ (each run from the previous one's end)")
    ax.set_ylabel(r"$|w(\ell/2)|/\ell$")
    ax.legend(fontsize="xx-small", ncol=2)
    fig.tight_layout()
    fig.savefig(out / "microchannel_series.png", dpi=120)
    plt.close(fig)


def series_label(d: int, length_in_s: float) -> str:
    return f"d = {d}, L = {length_in_s:g} S"


def report(rows: list, fits: dict):
    print(
        f"{'run':34s} {'w/l':>9s} {'left':>7s} {'W2/nu':>6s} {'downstr':>8s} {'lin/run':>8s} {'U err':>7s} {'wall s':>6s}"
    )
    for r in rows:
        if "tip" not in r:
            print(f"{r['label']:34s} failed: {r['failed']}")
            continue
        print(
            f"{r['label']:34s} {r['tip']:9.3e} {100 * r['tip_correction']:+6.2f}% {r['viscous_times']:6.0f} "
            f"{r['downstream']:+8.1e} {100 * r['linear_beam_vs_run']:+7.2f}% {100 * r['velocity_error']:+6.2f}% "
            f"{r['wall_s']:6.0f}"
        )
    for label, f in fits.items():
        if "slope" not in f:
            print(f"{label}: {f['note']}")
            continue
        onset = "none in range" if f["onset_chi"] is None else f"{f['onset_chi']:.3g}"
        print(
            f"{label}: linear-regime slope {f['slope']:.4f} over {f['linear_points']} points, w/l = "
            f"{f['coefficient']:.4g} chi; nonlinear (> {100 * NONLINEAR:g} % off) from chi = {onset}"
        )


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None)
    parser.add_argument("--d", type=int, nargs="+", default=[16, 24], help="cells per fiber diameter")
    parser.add_argument("--chi", type=float, nargs="+", default=DEFAULT_CHI)
    parser.add_argument("--length", type=float, nargs="+", default=[2.0], help="L / S (paper: 2; 3 as a check)")
    parser.add_argument("--bending", default="rod", choices=MODELS)
    parser.add_argument("--linear-below", type=float, default=1e-3, help="largest chi of the linear fit")
    parser.add_argument("--tolerance", type=float, default=2e-3, help="steady when the tip has this much left to go")
    parser.add_argument("--min-viscous-times", type=float, default=3.0, help="each run at least this many W^2/nu")
    parser.add_argument("--max-viscous-times", type=float, default=3000.0, help="each run at most this many W^2/nu")
    parser.add_argument("--out", default="runs/microchannel")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, fits = [], {}

    def save():  # after every run, so that a sweep cut short keeps what it finished
        (out / "microchannel_study.json").write_text(json.dumps({"runs": rows, "fits": fits}, indent=1))

    for d, length in itertools.product(args.d, args.length):
        previous = None  # (step, state) of the last finished run at this resolution
        for chi in sorted(args.chi):
            scene = scene_for(d, chi, length, args.bending)
            viscous = scene.channel_depth() ** 2 / scene.fluid.viscosity
            row = {
                "d": d,
                "length_s": length,
                "chi": chi,
                "label": f"{series_label(d, length)}, chi = {chi:g}",
                "cells": scene.domain.volume,
                "bending_stiffness": scene.particles.bending_stiffness,
            }
            t0 = time.perf_counter()
            sim = Simulation(scene, args.device)
            if previous is not None:
                sim.load_state(*previous)
            try:
                row |= steady(sim, run_to_steady(sim, viscous, args), viscous)
                previous = (sim.steps, sim.state())
            except FloatingPointError as err:
                row["failed"] = str(err)
            row["wall_s"] = time.perf_counter() - t0
            rows.append(row)
            save()
            result = row.get("failed") or f"w/l = {row['tip']:.4g} ({100 * row['tip_correction']:+.2f} % left)"
            print(f"{row['label']}: {result} ({sim.steps} steps in all, {row['wall_s']:.0f} s)", flush=True)
    for (d, length), group in itertools.groupby(rows, key=lambda r: (r["d"], r["length_s"])):
        fits[series_label(d, length)] = fit(list(group), args.linear_below)
    report(rows, fits)
    save()
    figures(rows, fits, out)
    print(f"wrote {out}/microchannel_study.json, microchannel_fig7.png, microchannel_series.png")


if __name__ == "__main__":
    main()
