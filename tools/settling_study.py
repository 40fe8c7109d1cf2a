"""Settling cylinder of Derksen (2020) §5.1 at several resolutions: plateau settling Reynolds number.

    python tools/settling_study.py [--device cuda:0] [--d 12 16] [--out runs/settling] [--steps-scale 1]

Each run is scenes/settling_rigid.toml with the diameter set to d cells (box 8d x 8d x 12d,
start 1.5 d below the lid, Ar = 4.15, gamma = 1.25, tau = 0.75); run length and output interval
scale with d^2 (the viscous time d^2 / nu). The plateau Re_s is the median of Re_s while the
cylinder's centre is between 8 d and 3 d above the bottom. Prints a table, writes
settling_study.json and settling_re.png (Re_s against t nu / d^2) in the output folder.
"""

import argparse
import json
import time
from pathlib import Path

import h5py
import numpy as np

from warpfib.run import run
from warpfib.scene import Scene

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "settling_rigid.toml"
STEPS_AT_12 = 50_000
INTERVAL_AT_12 = 250


def scene_for(d: int, steps_scale: float) -> Scene:
    """The rigid settling scene at d cells per diameter (only the resolution changes)."""
    base = Scene.load(SCENE)
    text = base.text
    scale = (d / 12.0) ** 2
    replacements = {
        "diameter = 12 ": f"diameter = {d} ",
        "position = [48.0, 48.0, 126.0]": f"position = [{4.0 * d}, {4.0 * d}, {10.5 * d}]",
        f"steps = {base.steps}": f"steps = {int(STEPS_AT_12 * scale * steps_scale)}",
        f"interval = {base.output.interval}": f"interval = {int(INTERVAL_AT_12 * scale)}",
    }
    for old, new in replacements.items():
        if old not in text:
            raise RuntimeError(f"{SCENE} no longer contains {old!r}; update this tool")
        text = text.replace(old, new)
    return Scene.from_text(text, name=f"settling_rigid_d{d}")


def plateau(path: Path, d: float) -> dict:
    with h5py.File(path) as f:
        z = f["series/position"][:, 0, 2]
        re = f["series/settling_reynolds"][:, 0]
        t = f["series/time"][:]
        nu = float(f.attrs["viscosity"])
    window = (z < 8.0 * d) & (z > 3.0 * d)
    if window.sum() < 3:
        raise RuntimeError(f"{path}: the cylinder never crossed 8d..3d above the bottom; run longer")
    return {
        "re_plateau": float(np.median(re[window])),
        "re_spread": float(np.ptp(re[window])),
        "t_visc": (t * nu / d**2).tolist(),
        "re": re.tolist(),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None)
    parser.add_argument("--d", type=int, nargs="+", default=[12, 16])
    parser.add_argument("--out", default="runs/settling")
    parser.add_argument("--steps-scale", type=float, default=1.0, help="fraction of the full run length")
    args = parser.parse_args()
    out = Path(args.out)
    rows = []
    for d in args.d:
        scene = scene_for(d, args.steps_scale)
        t0 = time.perf_counter()
        path = run(scene, args.device, out / f"d{d}", progress=False)
        wall = time.perf_counter() - t0
        rows.append({"d": d, "cells": scene.domain.volume, "steps": scene.steps, "wall_s": wall} | plateau(path, d))
        print(f"d = {d}: plateau Re_s = {rows[-1]['re_plateau']:.4f} ({scene.steps} steps, {wall:.0f} s)")
    ref = rows[0]["re_plateau"]
    print(f"{'d':>4} {'cells':>10} {'steps':>7} {'Re_s plateau':>12} {'vs d=' + str(rows[0]['d']):>8} {'wall s':>7}")
    for r in rows:
        r["difference"] = r["re_plateau"] / ref - 1.0
        print(f"{r['d']:4d} {r['cells']:10d} {r['steps']:7d} {r['re_plateau']:12.4f} {100 * r['difference']:7.2f}% {r['wall_s']:7.0f}")
    (out / "settling_study.json").write_text(json.dumps(rows, indent=1))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    for r in rows:
        ax.plot(r["t_visc"], r["re"], label=f"d = {r['d']} cells")
    ax.set_xlabel(r"$t\nu/d^2$")
    ax.set_ylabel(r"$Re_s$")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "settling_re.png", dpi=120)
    print(f"wrote {out / 'settling_study.json'} and {out / 'settling_re.png'}")


if __name__ == "__main__":
    main()
