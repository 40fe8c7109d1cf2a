"""Settling cylinder of Derksen (2020) §5.1: plateau Re_s and deflection against resolution and stiffness.

    python tools/settling_study.py [--device cuda:0] [--d 12 16] [--sigma 0.5 1 2 5 10 20 50]
                                   [--bending rod linear paper] [--segments 20] [--steps-scale 1]
                                   [--out runs/settling]

Each run is scenes/settling.toml (flexible, --sigma given, each --bending model) or
scenes/settling_rigid.toml (no --sigma) with the diameter set to d cells (box 8d x 8d x 12d,
start 1.5 d below the lid, Ar = 4.15, gamma = 1.25, tau = 0.75); run length and output interval
scale with d^2 (the viscous time d^2/nu). Plateau values are medians over the outputs with
t nu/d^2 >= 4 (past the start-up, Fig. 5) and the centre more than 3 d above the bottom (before
the wall slows it); dw drift is the relative change of dw from the first to the last third of
that window (how far from steady the plateau is). A run that stops (FloatingPointError: the
linear beam past a slope of 1, or a blow-up) is recorded as failed and the sweep goes on.
Prints a table per run and one with each stiffness's models side by side; writes
settling_study.json, settling_series.png (Re_s and dw/d against t nu/d^2, as Fig. 5) and, with
several sigma, settling_plateau.png (against 1/sigma, Fig. 6) to --out, run directories below it.
"""

import argparse
import itertools
import json
import time
from pathlib import Path

import h5py
import numpy as np

from warpfib.fiber import MODELS
from warpfib.run import run
from warpfib.scene import Scene

SCENES = Path(__file__).resolve().parents[1] / "scenes"
STEPS_AT_12 = 50_000
INTERVAL_AT_12 = 250
PLATEAU_FROM = 4.0  # viscous times d^2/nu
PLATEAU_ABOVE = 3.0  # diameters above the bottom


def scene_for(d: int, sigma, segments: int, bending: str, steps_scale: float) -> Scene:
    """The settling scene at d cells per diameter, stiffness sigma (None: rigid) and bending model."""
    base = Scene.load(SCENES / ("settling_rigid.toml" if sigma is None else "settling.toml"))
    scale = (d / 12.0) ** 2
    replacements = {
        "diameter = 12 ": f"diameter = {d} ",
        "position = [48.0, 48.0, 126.0]": f"position = [{4.0 * d}, {4.0 * d}, {10.5 * d}]",
        f"steps = {base.steps}": f"steps = {int(STEPS_AT_12 * scale * steps_scale)}",
        f"interval = {base.output.interval}": f"interval = {int(INTERVAL_AT_12 * scale)}\ncheckpoint = 0",
    }
    if sigma is not None:
        replacements |= {
            "sigma = 5.0 ": f"sigma = {sigma} ",
            "segments = 20 ": f"segments = {segments} ",
            'bending = "rod"': f'bending = "{bending}"',
        }
    text = base.text
    for old, new in replacements.items():
        if old not in text:
            raise RuntimeError(f"{base.name}.toml no longer contains {old!r}; update this tool")
        text = text.replace(old, new)
    tag = "rigid" if sigma is None else f"sigma{sigma:g}_ns{segments}_{bending}"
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
    third = max(1, window.sum() // 3)
    early, late = dw[window][:third].mean(), dw[window][-third:].mean()
    return {
        "re_plateau": float(np.median(re[window])),
        "re_spread": float(np.ptp(re[window])),
        "dw_plateau": float(np.median(dw[window])),
        "dw_drift": float(late / early - 1.0) if early != 0.0 else 0.0,
        "t_visc": t.tolist(),
        "re": re.tolist(),
        "dw": dw.tolist(),
    }


def figures(rows, out: Path):
    try:
        import matplotlib
    except ImportError:
        print("no figures: matplotlib is not installed (the JSON has every number)")
        return
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = [r for r in rows if "re_plateau" in r]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(5, 5), sharex=True)
    for r in done:
        top.plot(r["t_visc"], r["re"], label=r["label"])
        bottom.plot(r["t_visc"], r["dw"], label=r["label"])
    top.set_ylabel(r"$Re_s$")
    bottom.set_ylabel(r"$\Delta w/d$")
    bottom.set_xlabel(r"$t\nu/d^2$")
    top.legend(fontsize="xx-small")
    fig.tight_layout()
    fig.savefig(out / "settling_series.png", dpi=120)
    plt.close(fig)
    flexible = [r for r in done if r["sigma"] is not None]
    if len({r["sigma"] for r in flexible}) < 2:
        return
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(5, 5), sharex=True)

    def key(r):
        return r["d"], r["segments"], r["bending"]

    for (d, ns, bending), group in itertools.groupby(sorted(flexible, key=lambda r: (*key(r), r["sigma"])), key=key):
        group = list(group)
        inv = [1.0 / r["sigma"] for r in group]
        style = "o-" if bending == "rod" else "s--"
        top.plot(inv, [r["re_plateau"] for r in group], style, label=f"d = {d}, n_s = {ns}, {bending}")
        bottom.plot(inv, [-r["dw_plateau"] for r in group], style, label=f"d = {d}, n_s = {ns}, {bending}")
    bottom.set_xlabel(r"$1/\sigma$")
    top.set_ylabel(r"$(Re_s)_{ss}$")
    bottom.set_ylabel(r"$-(\Delta w)_{ss}/d$")
    top.legend(fontsize="x-small")
    fig.tight_layout()
    fig.savefig(out / "settling_plateau.png", dpi=120)
    plt.close(fig)


def report(rows):
    print(f"{'run':38s} {'cells':>9s} {'steps':>7s} {'Re_s':>8s} {'dw/d':>8s} {'drift':>7s} {'wall s':>7s}")
    for r in rows:
        if "re_plateau" not in r:
            print(f"{r['label']:38s} failed: {r['failed']}")
            continue
        print(
            f"{r['label']:38s} {r['cells']:9d} {r['steps']:7d} {r['re_plateau']:8.4f} {r['dw_plateau']:8.4f} "
            f"{100 * r['dw_drift']:+6.2f}% {r['wall_s']:7.0f}"
        )
    flexible = [r for r in rows if r["sigma"] is not None]
    if {r["bending"] for r in flexible} != {"rod", "linear"}:
        return
    print(
        f"{'d':>3s} {'n_s':>4s} {'sigma':>6s} {'Re_s rod':>9s} {'Re_s lin':>9s} {'dw/d rod':>9s} {'dw/d lin':>9s} {'rod/lin':>8s}"
    )
    pairs = {}
    for r in flexible:
        pairs.setdefault((r["d"], r["segments"], r["sigma"]), {})[r["bending"]] = r
    for (d, ns, sigma), pair in sorted(pairs.items()):
        values = [pair.get(b, {}).get(k) for k in ("re_plateau", "dw_plateau") for b in ("rod", "linear")]
        text = [f"{v:9.4f}" if v is not None else f"{'failed':>9s}" for v in values]
        ratio = f"{values[2] / values[3]:8.4f}" if None not in values[2:] and values[3] != 0.0 else f"{'-':>8s}"
        print(f"{d:3d} {ns:4d} {sigma:6g} {text[0]} {text[1]} {text[2]} {text[3]} {ratio}")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None)
    parser.add_argument("--d", type=int, nargs="+", default=[12, 16])
    parser.add_argument("--sigma", type=float, nargs="*", default=None, help="stiffness values; none: rigid")
    parser.add_argument("--bending", nargs="+", default=["rod", "linear"], choices=MODELS)
    parser.add_argument("--segments", type=int, nargs="+", default=[20])
    parser.add_argument("--out", default="runs/settling")
    parser.add_argument("--steps-scale", type=float, default=1.0, help="fraction of the full run length")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    models = args.bending if args.sigma else [None]
    for d, sigma, segments, bending in itertools.product(args.d, args.sigma or [None], args.segments, models):
        scene = scene_for(d, sigma, segments, bending, args.steps_scale)
        label = f"d={d} " + ("rigid" if sigma is None else f"sigma={sigma:g} n_s={segments} {bending}")
        row = {
            "d": d,
            "sigma": sigma,
            "segments": segments,
            "bending": bending,
            "label": label,
            "cells": scene.domain.volume,
            "steps": scene.steps,
        }
        t0 = time.perf_counter()
        try:
            row |= plateau(run(scene, args.device, out / scene.name, progress=False), d)
        except FloatingPointError as err:
            row["failed"] = str(err)
        row["wall_s"] = time.perf_counter() - t0
        rows.append(row)
        (out / "settling_study.json").write_text(json.dumps(rows, indent=1))
        result = row.get("failed") or f"plateau Re_s = {row['re_plateau']:.4f}, dw/d = {row['dw_plateau']:.4f}"
        print(f"{label}: {result} ({scene.steps} steps, {row['wall_s']:.0f} s)", flush=True)
    report(rows)
    figures(rows, out)
    print(f"wrote {out}/settling_study.json and figures")


if __name__ == "__main__":
    main()
