"""Fibers breaking in the stirred tank: the strain they reach unbroken, and the bodies and length
distribution of a run that breaks, against tN.

    python tools/breakage_tank.py strain RUN [--from 0.5] [--json strain.json]
    python tools/breakage_tank.py lengths RUN [--json lengths.json]

strain: over the rows of an unbroken run (its series.h5) from the fraction --from of its time
on, the median, 90th, 99th percentile and largest of the fibers' largest joint strains
(series `bending_strain_percentiles`), each averaged over those rows; the 99th is the
break_strain a breaking run takes (tools/gpu/breakage.sh). lengths: per row of a run that
breaks, tN, the bodies held, their mean length (segments and fraction of l) and the breaks so
far, and the length distribution (bodies per length in segments) at its first, middle and last
rows. Both print what they read and write JSON.
"""

import argparse
import json
import sys

import numpy as np

from warpfib.io.hdf5 import reading_series
from warpfib.scene import Scene


def series(run: str) -> tuple:
    """(the run's scene, its series datasets as arrays)."""
    with reading_series(f"{run}/series.h5") as f:
        scene = Scene.from_text(f.attrs["scene"])
        data = {key: f["series"][key][()] for key in f["series"]}
    return scene, data


def revolutions(scene, steps: np.ndarray) -> np.ndarray:
    return steps / scene.impeller.steps_per_revolution if scene.impeller is not None else steps.astype(float)


def strain(run: str, start: float) -> dict:
    scene, data = series(run)
    tn = revolutions(scene, data["step"])
    rows = tn >= start * tn[-1]
    percentiles = data["bending_strain_percentiles"][rows].mean(axis=0)
    names = ("median", "p90", "p99", "max")
    out = {"run": run, "rows": int(rows.sum()), "tN": [float(tn[rows][0]), float(tn[-1])]}
    out |= {name: float(value) for name, value in zip(names, percentiles)}
    print(
        f"{run}: {out['rows']} rows, tN {out['tN'][0]:.1f} .. {out['tN'][1]:.1f}: fibers' largest strain median "
        f"{out['median']:.3g}, 90th {out['p90']:.3g}, 99th {out['p99']:.3g}, max {out['max']:.3g}"
    )
    return out


def lengths(run: str) -> dict:
    scene, data = series(run)
    tn = revolutions(scene, data["step"])
    n_s = scene.particles.segments
    out = {
        "run": run,
        "break_strain": scene.particles.break_strain,
        "segments": n_s,
        "tN": tn.tolist(),
        "bodies": data["fiber_count"].tolist(),
        "mean_length_segments": data["mean_length"].tolist(),
        "breaks": data["breaks"].tolist(),
    }
    picks = sorted({0, len(tn) // 2, len(tn) - 1})
    out["distribution"] = {f"{tn[i]:.2f}": data["length_distribution"][i].tolist() for i in picks}
    for i in range(0, len(tn), max(1, len(tn) // 10)):
        print(
            f"tN {tn[i]:7.2f}: {data['fiber_count'][i]:5d} bodies, mean length {data['mean_length'][i]:.3f} segments "
            f"({data['mean_length'][i] / n_s:.3f} l), {data['breaks'][i]} breaks"
        )
    for key, counts in out["distribution"].items():
        print(f"tN {key}: bodies per length 1 .. {n_s} segments: {counts[1:]}")
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("what", choices=["strain", "lengths"])
    parser.add_argument("run")
    parser.add_argument("--from", dest="start", type=float, default=0.5)
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    out = strain(args.run, args.start) if args.what == "strain" else lengths(args.run)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    sys.exit(main())
