"""Settling cylinder of Derksen (2020) §5.1: plateau Re_s and deflection against resolution and stiffness.

    python tools/settling_study.py [--device cuda:0] [--d 12 16] [--sigma 0.5 1 2 5 10 20 50]
                                   [--segments 20] [--steps-scale 1] [--out runs/settling]

Each run is scenes/settling.toml (flexible, --sigma given) or scenes/settling_rigid.toml (no
--sigma) with the diameter set to d cells (box 8d x 8d x 12d, start 1.5 d below the lid,
Ar = 4.15, gamma = 1.25, tau = 0.75); run length and output interval scale with d^2 (the
viscous time d^2/nu). Plateau values are medians over the outputs with t nu/d^2 >= 4 (past the
start-up, Fig. 5) and the centre more than 3 d above the bottom (before the wall slows it).
Prints a table; writes settling_study.json, settling_series.png (Re_s and dw/d against
t nu/d^2, as Fig. 5) and, with several sigma, settling_plateau.png (against 1/sigma, Fig. 6).
"""

import argparse
import itertools
import json
import time
from pathlib import Path

import h5py
import numpy as np

from warpfib.run import run
from warpfib.scene import Scene

SCENES = Path(__file__).resolve().parents[1] / "scenes"
STEPS_AT_12 = 50_000
INTERVAL_AT_12 = 250
PLATEAU_FROM = 4.0  # viscous times d^2/nu
PLATEAU_ABOVE = 3.0  # diameters above the bottom


def scene_for(d: int, sigma, segments: int, steps_scale: float) -> Scene:
    """The settling scene at d cells per diameter and stiffness sigma (None: rigid)."""
    base = Scene.load(SCENES / ("settling_rigid.toml" if sigma is None else "settling.toml"))
    scale = (d / 12.0) ** 2
    replacements = {
        "diameter = 12 ": f"diameter = {d} ",
        "position = [48.0, 48.0, 126.0]": f"position = [{4.0 * d}, {4.0 * d}, {10.5 * d}]",
        f"steps = {base.steps}": f"steps = {int(STEPS_AT_12 * scale * steps_scale)}",
        f"interval = {base.output.interval}": f"interval = {int(INTERVAL_AT_12 * scale)}\ncheckpoint = 0",
    }
    if sigma is not None:
        replacements |= {"sigma = 5.0 ": f"sigma = {sigma} ", "segments = 20 ": f"segments = {segments} "}
    text = base.text
    for old, new in replacements.items():
        if old not in text:
            raise RuntimeError(f"{base.name}.toml no longer contains {old!r}; update this tool")
        text = text.replace(old, new)
    tag = "rigid" if sigma is None else f"sigma{sigma:g}_ns{segments}"
    return Scene.from_text(text, name=f"settling_d{d}_{tag}")


def plateau(path: Path, d: float) -> dict:
    with h5py.File(path) as f:
        s = f["series"]
        t = s["time"][:] * float(f.attrs["viscosity"]) / d**2
        z = s["position"][:, 0, 2]
        re = s["settling_reynolds"][:, 0]
        dw = s["delta_w"][:, 0, 1] if "delta_w" in s else np.zeros_like(re)
    window = (t >= PLATEAU_FROM) & (z > PLATEAU_ABOVE * d)
    if window.sum() < 3:
        raise RuntimeError(f"{path}: fewer than 3 outputs past t nu/d^2 = {PLATEAU_FROM} above {PLATEAU_ABOVE} d")
    return {
        "re_plateau": float(np.median(re[window])),
        "re_spread": float(np.ptp(re[window])),
        "dw_plateau": float(np.median(dw[window])),
        "t_visc": t.tolist(),
        "re": re.tolist(),
        "dw": dw.tolist(),
    }


def figures(rows, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(5, 5), sharex=True)
    for r in rows:
        top.plot(r["t_visc"], r["re"], label=r["label"])
        bottom.plot(r["t_visc"], r["dw"], label=r["label"])
    top.set_ylabel(r"$Re_s$")
    bottom.set_ylabel(r"$\Delta w/d$")
    bottom.set_xlabel(r"$t\nu/d^2$")
    top.legend(fontsize="x-small")
    fig.tight_layout()
    fig.savefig(out / "settling_series.png", dpi=120)
    flexible = [r for r in rows if r["sigma"] is not None]
    if len({r["sigma"] for r in flexible}) < 2:
        return
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(5, 5), sharex=True)
    for (d, ns), group in itertools.groupby(sorted(flexible, key=lambda r: (r["d"], r["segments"], r["sigma"])), key=lambda r: (r["d"], r["segments"])):
        group = list(group)
        inv = [1.0 / r["sigma"] for r in group]
        top.plot(inv, [r["re_plateau"] for r in group], "o-", label=f"d = {d}, n_s = {ns}")
        bottom.plot(inv, [-r["dw_plateau"] for r in group], "o-", label=f"d = {d}, n_s = {ns}")
    bottom.set_xlabel(r"$1/\sigma$")
    top.set_ylabel(r"$(Re_s)_{ss}$")
    bottom.set_ylabel(r"$-(\Delta w)_{ss}/d$")
    top.legend(fontsize="x-small")
    fig.tight_layout()
    fig.savefig(out / "settling_plateau.png", dpi=120)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None)
    parser.add_argument("--d", type=int, nargs="+", default=[12, 16])
    parser.add_argument("--sigma", type=float, nargs="*", default=None, help="stiffness values; none: rigid")
    parser.add_argument("--segments", type=int, nargs="+", default=[20])
    parser.add_argument("--out", default="runs/settling")
    parser.add_argument("--steps-scale", type=float, default=1.0, help="fraction of the full run length")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for d, sigma, segments in itertools.product(args.d, args.sigma or [None], args.segments):
        scene = scene_for(d, sigma, segments, args.steps_scale)
        t0 = time.perf_counter()
        path = run(scene, args.device, out / scene.name, progress=False)
        wall = time.perf_counter() - t0
        label = f"d={d} " + ("rigid" if sigma is None else f"sigma={sigma:g} n_s={segments}")
        rows.append({"d": d, "sigma": sigma, "segments": segments, "label": label, "cells": scene.domain.volume,
                     "steps": scene.steps, "wall_s": wall} | plateau(path, d))  # fmt: skip
        r = rows[-1]
        print(f"{label}: plateau Re_s = {r['re_plateau']:.4f}, dw/d = {r['dw_plateau']:.4f} ({scene.steps} steps, {wall:.0f} s)")
    print(f"{'run':28s} {'cells':>9s} {'steps':>7s} {'Re_s':>8s} {'vs first':>8s} {'dw/d':>8s} {'wall s':>7s}")
    for r in rows:
        r["re_vs_first"] = r["re_plateau"] / rows[0]["re_plateau"] - 1.0
        print(f"{r['label']:28s} {r['cells']:9d} {r['steps']:7d} {r['re_plateau']:8.4f} {100 * r['re_vs_first']:7.2f}% "
              f"{r['dw_plateau']:8.4f} {r['wall_s']:7.0f}")  # fmt: skip
    (out / "settling_study.json").write_text(json.dumps(rows, indent=1))
    figures(rows, out)
    print(f"wrote {out}/settling_study.json and figures")


if __name__ == "__main__":
    main()
