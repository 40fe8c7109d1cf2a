"""Drag of a fixed sphere in a periodic cube against Hasimoto / Sangani & Acrivos.

    python tools/sphere_drag.py [--device cuda:0] [--d 6 12] [--tau 0.75] [--iterations 1] [--json sphere_drag.json]

A sphere of d cells held still in a periodic cube of 8d/3 cells (volume fraction c = 0.0276)
pushed by a body force g: at steady state the drag is g L^3 and, with U the superficial
velocity, F / (6 pi mu a U K(c)) should be 1, where
1/K = 1 - 1.7601 c^(1/3) + c - 1.5593 c^2 + 3.9799 c^(8/3) - 3.0734 c^(10/3).
Markers as in a scene (0.5 cells apart, retracted 0.3 cells). The defaults are the production
settings (tau = 0.75, one forcing iteration); the CPU test suite checks d = 6 at tau = 1.5 with
three iterations (tests/test_immersed.py).
"""

import argparse
import json
import time

import numpy as np
import warp as wp

from bench_lattice import device_record  # same directory: run as python tools/sphere_drag.py

from warpfib.fluid import Fluid, LatticeConfig
from warpfib.immersed import ImmersedBoundary
from warpfib.markers import sphere_template
from warpfib.markers import RETRACTION

G = 1e-6  # body force: a particle Reynolds number far below 1


def drag_ratio(device, d, tau, iterations, tol=1e-5, chunk=250, max_steps=200_000) -> dict:
    n = int(round(8 * d / 3))
    fluid = Fluid(LatticeConfig((n, n, n), tau, force_field=True, body_force=(G, 0.0, 0.0)), device)
    fluid.set_equilibrium()
    t = sphere_template(d)
    pos = t.positions - RETRACTION * t.normals + n / 2
    arrays = [
        wp.array(a.astype(np.float32), dtype=wp.vec3, device=fluid.device)
        for a in (pos, np.zeros_like(pos), np.full((1, 3), n / 2))
    ]
    ib = ImmersedBoundary(fluid, t.areas, [0, t.count], [0], iterations)
    start, prev, U = time.perf_counter(), 0.0, None
    while fluid.steps < max_steps:
        for _ in range(chunk):
            ib.apply(*arrays)
            fluid.step()
        mean = float(fluid.velocity()[..., 0].mean())
        if abs(mean - prev) < tol * abs(mean):
            U = mean
            break
        prev = mean
    if U is None:
        raise SystemExit(f"d = {d}: no steady state within {max_steps} steps")
    c = np.pi / 6 * d**3 / n**3
    K = 1.0 / (1 - 1.7601 * c ** (1 / 3) + c - 1.5593 * c**2 + 3.9799 * c ** (8 / 3) - 3.0734 * c ** (10 / 3))
    nu = (tau - 0.5) / 3.0
    return {
        "d": d,
        "box": n,
        "tau": tau,
        "iterations": iterations,
        "volume_fraction": c,
        "steps": fluid.steps,
        "superficial_velocity": U,
        "ratio": G * n**3 / (6 * np.pi * nu * (d / 2) * U * K),
        "wall_s": time.perf_counter() - start,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None)
    parser.add_argument("--d", type=float, nargs="+", default=[6.0, 12.0])
    parser.add_argument("--tau", type=float, default=0.75)
    parser.add_argument("--iterations", type=int, default=1)
    parser.add_argument("--json", default="sphere_drag.json")
    args = parser.parse_args()
    device = wp.get_device(args.device)
    rows = [drag_ratio(device, d, args.tau, args.iterations) for d in args.d]
    for r in rows:
        print(
            f"d = {r['d']:g} in {r['box']}^3, tau = {r['tau']}, {r['iterations']} iteration(s): "
            f"drag / Sangani-Acrivos = {r['ratio']:.4f} ({r['steps']} steps, {r['wall_s']:.0f} s)"
        )
    with open(args.json, "w") as fh:
        json.dump({"tool": "sphere_drag", **device_record(device), "runs": rows}, fh, indent=2)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
