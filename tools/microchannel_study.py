"""Clamped fiber in micro channel flow, Derksen (2020) §5.2 and Fig. 7: tip deflection against chi.

    python tools/microchannel_study.py [--device cuda:0] [--d 16 24] [--chi 1e-4 ... 1e-1]
                                       [--length 2] [--linear-below 1e-3] [--steps-scale 1]
                                       [--out runs/microchannel]

Each run is scenes/microchannel.toml with the channel rebuilt at d cells per fiber diameter
(d = 0.85 W, l = 4.3 d, l = 0.6 S, L = --length x S, each rounded to whole cells; the tool
checks that d = 16, L = 2 S gives the scene file's numbers), the flow held at Re_W = U W / nu
= 0.1 and the stiffness EI of chi = rho nu U l^2 d / EI: chi varies through EI at a fixed flow
rate, as in the paper. Runs last VISCOUS_TIMES gap viscous times W^2 / nu (times --steps-scale).

Per run: the steady tip deflection |w(l/2)|/l (mean over the last quarter of the outputs), its
drift (relative change from the quarter before: how far from steady the run ended), its world
component along the flow (positive: the fiber bends downstream), the measured superficial
velocity and the body force that held it, and the cantilever check: the tip deflection that
the clamped beam operator gives under the run's last bending loads (equal to the run's own at
steady state) and that of the exact Euler–Bernoulli cantilever under the same piecewise-
constant loads (the operator's discretisation error, O(1/n_s^2)). A run that bends past any
meaning (a segment slope beyond 1) is recorded as failed and the sweep goes on.

Per resolution: the slope of log(w/l) against log(chi) fitted over chi <= --linear-below, the
proportional fit w/l = c chi over the same points, and the onset of nonlinearity, the chi (log-
interpolated) where w/l first departs from c chi by more than 5 % (the paper: chi ~ 1e-2).
Writes microchannel_study.json, microchannel_fig7.png (w3/l against chi, log-log, as Fig. 7)
and microchannel_series.png (w/l against t nu / W^2, for convergence), run directories under --out.
"""

import argparse
import itertools
import json
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from warpfib.beam import BeamOperator
from warpfib.bodies import quat_rotate
from warpfib.run import run
from warpfib.scene import DEFAULT_SEGMENTS, MIN_SEGMENT_LENGTH, Scene

SCENES = Path(__file__).resolve().parents[1] / "scenes"
D_OVER_W = 0.85  # s/W = d/W (§5.2)
ASPECT = 4.3  # l/d of Wexler et al.'s data set (§5.2; see scenes/microchannel.toml)
L_OVER_S = 0.60  # l/S (§5.2)
REYNOLDS_W = 0.1  # U W / nu (Table 1)
BASE = (16, 2.0)  # d and L/S of scenes/microchannel.toml
VISCOUS_TIMES = 3.0  # run length in W^2 / nu: d = 8 is steady to 1e-4 after 1.2 (chi = 1e-3)
OUTPUTS = 60  # series rows a run
WINDOW = 0.25  # fraction of the outputs the steady values are averaged over
NONLINEAR = 0.05  # departure from the proportional fit that marks the nonlinear regime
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
            d=d, depth=depth, width=width, length=round(length_in_s * width), fiber=fiber,
            segments=min(DEFAULT_SEGMENTS, int(fiber // MIN_SEGMENT_LENGTH)), velocity=REYNOLDS_W * nu / depth,
        )  # fmt: skip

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


def scene_for(d: int, chi: float, length_in_s: float, steps_scale: float) -> Scene:
    base = Scene.load(SCENES / "microchannel.toml")
    nu = base.fluid.viscosity
    channel = Channel.at(d, length_in_s, nu)
    steps = int(VISCOUS_TIMES * channel.depth**2 / nu * steps_scale)
    replacements = {old: channel.lines()[key] for key, old in Channel.at(*BASE, nu).lines().items()}
    replacements |= {
        "chi = 1e-3 ": f"chi = {chi:g} ",
        f"interval = {base.output.interval}": f"interval = {max(1, steps // OUTPUTS)}\ncheckpoint = 0",
        f"steps = {base.steps}": f"steps = {steps}",
    }
    text = base.text
    for old, new in replacements.items():
        if old not in text:
            raise RuntimeError(f"microchannel.toml no longer contains {old!r}; update this tool")
        text = text.replace(old, new)
    return Scene.from_text(text, name=f"microchannel_d{d}_L{length_in_s:g}S_chi{chi:g}")


def cantilever_tip(load: np.ndarray, length: float, bending_stiffness: float) -> np.ndarray:
    """Exact Euler–Bernoulli tip deflection of a cantilever under piecewise-constant loads (n_s, 2):
    a unit load at distance xi from the clamp lifts the tip by xi^2 (3 l - xi) / (6 EI)."""
    edges = np.linspace(0.0, length, len(load) + 1)
    integral = length * edges**3 / 6.0 - edges**4 / 24.0
    return np.diff(integral) @ load / bending_stiffness


def steady(path: Path, scene: Scene) -> dict:
    p = scene.particles
    with h5py.File(path) as f:
        s = f["series"]
        t = s["time"][:] * scene.fluid.viscosity / scene.channel_depth() ** 2
        tip = s["tip_deflection"][:, 0]
        velocity, force = s["superficial_velocity"][:], s["body_force"][:]
        load, quat = s["bending_load"][-1, 0], s["quaternion"][-1, 0]
    magnitude = np.linalg.norm(tip, axis=1)
    n = max(2, int(WINDOW * len(t)))
    last, before = slice(-n, None), slice(-2 * n, -n)
    beam = BeamOperator(p.segments, p.length, "clamped")
    by_operator = np.linalg.norm(beam.edge_deflections(beam.deflect(load[None], p.bending_stiffness))[0, -1]) / p.length
    exact = np.linalg.norm(cantilever_tip(load, p.length, p.bending_stiffness)) / p.length
    world = quat_rotate(quat, np.concatenate([[0.0], tip[last].mean(axis=0)]))
    return {
        "tip": float(magnitude[last].mean()),
        "tip_drift": float(magnitude[last].mean() / magnitude[before].mean() - 1.0),
        "downstream": float(world[scene.flow.axis]),
        "tip_operator": float(by_operator),
        "operator_vs_run": float(by_operator / magnitude[-1] - 1.0),
        "tip_cantilever": float(exact),
        "cantilever_vs_run": float(exact / magnitude[-1] - 1.0),
        "superficial_velocity": float(velocity[last].mean()),
        "velocity_error": float(velocity[last].mean() / scene.flow.superficial_velocity - 1.0),
        "body_force": float(force[last].mean()),
        "t_visc": t.tolist(),
        "tip_series": magnitude.tolist(),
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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ordered = sorted(rows, key=lambda r: (r["d"], r["length_s"], r["chi"]))
    groups = itertools.groupby(ordered, key=lambda r: (r["d"], r["length_s"]))
    fig, ax = plt.subplots(figsize=(5, 4))
    for (d, length), group in groups:
        done = [r for r in group if "tip" in r]
        label = series_label(d, length)
        (line,) = ax.loglog([r["chi"] for r in done], [r["tip"] for r in done], "o-", label=label)
        f = fits[label]
        if "coefficient" in f:
            chi = np.array([done[0]["chi"], done[-1]["chi"]])
            ax.loglog(chi, f["coefficient"] * chi, "--", color=line.get_color(), lw=0.8)
            if f["onset_chi"] is not None:
                ax.axvline(f["onset_chi"], ls=":", color=line.get_color(), lw=0.8)
    ax.set_xlabel(r"$\chi = \rho\nu U\ell^2 d / EI$")
    ax.set_ylabel(r"$w_3/\ell$ (tip)")
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(out / "microchannel_fig7.png", dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for r in rows:
        if "tip_series" in r:
            ax.semilogy(r["t_visc"], r["tip_series"], lw=0.8, label=r["label"])
    ax.set_xlabel(r"$t\nu/W^2$")
    ax.set_ylabel(r"$|w(\ell/2)|/\ell$")
    ax.legend(fontsize="xx-small", ncol=2)
    fig.tight_layout()
    fig.savefig(out / "microchannel_series.png", dpi=120)
    plt.close(fig)


def series_label(d: int, length_in_s: float) -> str:
    return f"d = {d}, L = {length_in_s:g} S"


def report(rows: list, fits: dict):
    print(f"{'run':34s} {'w/l':>9s} {'drift':>7s} {'downstr':>8s} {'op/run':>7s} {'exact/run':>9s} {'U err':>7s} {'wall s':>6s}")
    for r in rows:
        if "tip" not in r:
            print(f"{r['label']:34s} failed: {r['failed']}")
            continue
        print(f"{r['label']:34s} {r['tip']:9.3e} {100 * r['tip_drift']:+6.2f}% {r['downstream']:+8.1e} "
              f"{100 * r['operator_vs_run']:+6.2f}% {100 * r['cantilever_vs_run']:+8.2f}% "
              f"{100 * r['velocity_error']:+6.2f}% {r['wall_s']:6.0f}")  # fmt: skip
    for label, f in fits.items():
        if "slope" not in f:
            print(f"{label}: {f['note']}")
            continue
        onset = "none in range" if f["onset_chi"] is None else f"{f['onset_chi']:.3g}"
        print(f"{label}: linear-regime slope {f['slope']:.4f} over {f['linear_points']} points, w/l = "
              f"{f['coefficient']:.4g} chi; nonlinear (> {100 * NONLINEAR:g} % off) from chi = {onset}")  # fmt: skip


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None)
    parser.add_argument("--d", type=int, nargs="+", default=[16, 24], help="cells per fiber diameter")
    parser.add_argument("--chi", type=float, nargs="+", default=DEFAULT_CHI)
    parser.add_argument("--length", type=float, nargs="+", default=[2.0], help="L / S (paper: 2; 3 as a check)")
    parser.add_argument("--linear-below", type=float, default=1e-3, help="largest chi of the linear fit")
    parser.add_argument("--steps-scale", type=float, default=1.0, help="fraction of the full run length")
    parser.add_argument("--out", default="runs/microchannel")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, fits = [], {}

    def save():  # after every run, so that a sweep cut short keeps what it finished
        (out / "microchannel_study.json").write_text(json.dumps({"runs": rows, "fits": fits}, indent=1))

    for d, length, chi in itertools.product(args.d, args.length, args.chi):
        scene = scene_for(d, chi, length, args.steps_scale)
        row = {"d": d, "length_s": length, "chi": chi, "label": f"{series_label(d, length)}, chi = {chi:g}",
               "cells": scene.domain.volume, "steps": scene.steps, "bending_stiffness": scene.particles.bending_stiffness}  # fmt: skip
        t0 = time.perf_counter()
        try:
            path = run(scene, args.device, out / scene.name, progress=False)
            row |= steady(path, scene)
        except FloatingPointError as err:
            row["failed"] = str(err)
        row["wall_s"] = time.perf_counter() - t0
        rows.append(row)
        save()
        result = row.get("failed") or f"w/l = {row['tip']:.4g} (drift {100 * row['tip_drift']:+.2f} %)"
        print(f"{row['label']}: {result} ({scene.steps} steps, {row['wall_s']:.0f} s)", flush=True)
    for (d, length), group in itertools.groupby(rows, key=lambda r: (r["d"], r["length_s"])):
        fits[series_label(d, length)] = fit(list(group), args.linear_below)
    report(rows, fits)
    save()
    figures(rows, fits, out)
    print(f"wrote {out}/microchannel_study.json, microchannel_fig7.png, microchannel_series.png")


if __name__ == "__main__":
    main()
