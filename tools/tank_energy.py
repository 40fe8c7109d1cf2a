"""Energy balance of a single-phase tank: the impeller's power 2 pi N Gamma against the viscous
dissipation of the liquid (tools/energy_budget.py), both averaged over the last revolution, for
scenes/ci_tank_single.toml scaled up by whole factors (same Re = 2 and shape, D = 12 x scale).

    python tools/tank_energy.py --device cpu --scale 1
    python tools/tank_energy.py --device cuda:0 --scale 1 2 4 --json tank_energy.json
    python tools/tank_energy.py --device cpu --scale 1 --revolutions 8   # periodic by then?

Runs --revolutions revolutions [2] and prints per scale, over the last one, the power, the force
field's power sum F.u and the dissipation, and the balance split in its two errors, each with
its convergence order p = log(e_coarse / e_fine) / log(D_fine / D_coarse) from the scale before:
  slip       sum F.u / 2 pi N Gamma: the liquid at the markers lags the impeller (the immersed
             boundary's slip), so the force field does less work than the drive;
  estimator  dissipation / sum F.u: the strain rate read from the populations (tools/energy_budget.py)
             misses part of the dissipation where the strain jumps across the blades.
Their product is dissipation / power.
"""

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import warp as wp

from energy_budget import EnergyBudget

from warpfib.scene import Scene
from warpfib.scene.overrides import assign
from warpfib.simulation import Simulation

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "ci_tank_single.toml"
LENGTHS = ("diameter", "blade_width", "blade_thickness", "hub_diameter", "hub_height", "shaft_diameter")


def scaled(scale: int, revolutions: int = 2) -> Scene:
    """The tiny tank with every length times `scale` and the steps times scale^2 (fixed Re and nu),
    run for `revolutions` revolutions."""
    text, base = SCENE.read_text(), Scene.load(SCENE)
    impeller = base.impeller
    for key in LENGTHS:
        text = assign(text, f"impeller.{key}={getattr(impeller, key) * scale}")
    text = assign(text, f"domain.size={[n * scale for n in base.domain.shape]}")
    for key in ("steps_per_revolution", "ramp_steps"):
        text = assign(text, f"impeller.{key}={round(getattr(impeller, key) * scale**2)}")
    revolution = round(impeller.steps_per_revolution * scale**2)
    text = assign(text, f"output.interval={revolution}")
    return Scene.from_text(assign(text, f"run.steps={revolutions * revolution}"), name=f"ci_tank_single_x{scale}")


def balance(scene: Scene, device=None, samples: int = 90) -> dict:
    """Run the scene's revolutions; the last one's mean power, F.u and dissipation."""
    sim = Simulation(scene, device)
    revolution = scene.output.interval
    sim.advance(scene.steps - revolution)
    sim.observables()  # forget the first revolution's torque
    budget, every = EnergyBudget(sim.fluid), max(1, revolution // samples)
    measured = []
    while sim.steps < scene.steps:
        sim.advance(min(every, scene.steps - sim.steps))
        measured.append(budget.measure())
    dissipation, field = np.mean(measured, axis=0)
    power = 2.0 * math.pi * scene.impeller.revolutions_per_step * sim.observables()["torque_fluid"]
    return {
        "diameter": scene.impeller.diameter,
        "cells": scene.domain.volume,
        "power": power,
        "field_power": field,
        "dissipation": dissipation,
        "slip": field / power,
        "estimator": dissipation / field,
        "dissipation_over_power": dissipation / power,
    }


def order(coarse: dict, fine: dict, key: str) -> float:
    """Convergence order of 1 - ratio `key` from the coarse to the fine result."""
    return math.log((1.0 - coarse[key]) / (1.0 - fine[key])) / math.log(fine["diameter"] / coarse["diameter"])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None)
    parser.add_argument("--scale", type=int, nargs="+", default=[1])
    parser.add_argument("--revolutions", type=int, default=2, help="revolutions run; the last is measured (>= 2)")
    parser.add_argument("--json", default=None, help="write the results here")
    args = parser.parse_args(argv)
    if args.revolutions < 2:
        parser.error("--revolutions must be at least 2 (the first revolution is the start-up)")
    wp.config.quiet = True
    results = []
    print(
        "   D      cells  power 2piNG     sum F.u  dissipation  slip F.u/P  order  estim D/F.u  order  diss/P  wall s"
    )
    for scale in args.scale:
        start = time.perf_counter()
        r = balance(scaled(scale, args.revolutions), args.device)
        r["wall_s"] = time.perf_counter() - start
        if results:
            r["slip_order"], r["estimator_order"] = (order(results[-1], r, key) for key in ("slip", "estimator"))
        results.append(r)
        orders = [f"{r[key]:6.2f}" if key in r else " " * 6 for key in ("slip_order", "estimator_order")]
        print(
            f"{r['diameter']:5.0f} {r['cells']:10d} {r['power']:12.5e} {r['field_power']:11.5e} "
            f"{r['dissipation']:12.5e} {r['slip']:11.4f} {orders[0]} {r['estimator']:12.4f} {orders[1]} "
            f"{r['dissipation_over_power']:7.4f} {r['wall_s']:7.1f}",
            flush=True,
        )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
