"""Benchmark the immersed-boundary stage and the body update against the lattice step.

    python tools/bench_ibm.py [--device cuda:0] [--steps 50] [--json bench_ibm.json] [--small]

The paper's tank load: 411 rigid cylinders, l/d = 4, d = 12 cells, placed at random in the
251 x 251 x 240 walled box (solids fraction 0.148). Per step it times, each with a device
synchronisation around it: the lattice step of the same fluid (with its force field), the IB
stage (marker placement, u* interpolation, forcing iterations, spreading, segment sums and the
internal-momentum integral, each also alone), the contact stage (random placement keeps
most bodies apart, so this is mostly its pre-check cost) and the body update (filtered loads
and Newton–Euler, on the device since the host version missed its target; with contacts near,
its sub-steps). On a GPU it also lists the device time of every kernel of a whole step.
Targets: IB stage <= 50 % of the lattice step; body update <= 15 % of the whole step.
--small runs a 63 x 63 x 60 box with 6 cylinders (a CPU smoke test).
"""

import argparse
import json
import time

import warp as wp

from bench_lattice import device_record, timed as per_call  # same directory: run as python tools/bench_ibm.py

from warpfib.scene import Scene
from warpfib.simulation import Simulation

# The tank of the paper with l/d = 4 cylinders of d cells (placement appended by the caller).
TANK_HEAD = """
[domain]
size = [{nx}, {nx}, {nz}]
[fluid]
tau = 0.75
[groups]
Ar = 4.15
[particles]
shape = "cylinder"
diameter = {d}
aspect = 4
gamma = 1.25
"""
RANDOM_PLACEMENT = "count = {count}\nseed = 1\n[run]\nsteps = 1\n"


def kernel_breakdown(device, fn, repeats) -> dict:
    """Device time per call of each kernel fn launches (CUDA events; empty on the CPU), in ms."""
    if not device.is_cuda:
        return {}
    fn()
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_MEMCPY | wp.TIMING_MEMSET)
    for _ in range(repeats):
        fn()
    totals = {}
    for r in wp.timing_end():
        totals[r.name] = totals.get(r.name, 0.0) + r.elapsed / repeats
    return dict(sorted(totals.items(), key=lambda kv: -kv[1]))


def print_kernels(kernels: dict, what: str):
    """The kernel_breakdown of `what`, largest first (nothing on the CPU)."""
    if kernels:
        print(f"device time of {what} by kernel (CUDA events):")
        for name, ms in kernels.items():
            print(f"  {ms:8.3f} ms  {name}")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--json", default="bench_ibm.json")
    parser.add_argument("--small", action="store_true")
    args = parser.parse_args()
    nx, nz, count = (63, 60, 6) if args.small else (251, 240, 411)
    t0 = time.perf_counter()
    scene = Scene.from_text(
        TANK_HEAD.format(nx=nx, nz=nz, d=12) + RANDOM_PLACEMENT.format(count=count), name="tank_bench"
    )
    sim = Simulation(scene, args.device)
    setup = time.perf_counter() - t0
    device = sim.device
    sim.advance(3)  # compile and warm up every stage

    def whole_step():
        sim.step()

    b, st = sim.bodies, sim.stages
    pose = (b.position32, b.quat32)
    times = {
        "lattice_step": per_call(device, sim.fluid.step, args.steps),
        "ib_stage": per_call(
            device, lambda: [st[name].apply() for name in ("markers", "forcing", "inside")], args.steps
        ),
        "  marker_placement": per_call(device, st["markers"].apply, args.steps),
        "  forcing": per_call(
            device, lambda: sim.ib.apply(sim.markers.position, sim.markers.velocity, b.position32), args.steps
        ),
        "  internal_momentum": per_call(device, lambda: sim.internal.measure(*pose), args.steps),
        "contacts": per_call(device, lambda: sim.contacts.compute(b.pose, sim.fluid.wall_velocity), args.steps),
        "body_update": per_call(device, st["motion"].apply, args.steps),
        "whole_step": per_call(device, whole_step, args.steps),
    }
    kernels = kernel_breakdown(device, whole_step, 10)
    record = {
        "tool": "bench_ibm",
        **device_record(device),
        "grid": list(scene.domain.shape),
        "cylinders": count,
        "markers": sim.markers.n_markers,
        "markers_per_cylinder": sim.markers.n_markers // count,
        "forcing_iterations": scene.forcing.iterations,
        "setup_s": setup,
        "ms": {k: 1e3 * v for k, v in times.items()},
        "kernel_ms_per_step": kernels,
        "ib_over_lattice": times["ib_stage"] / times["lattice_step"],
        "body_update_over_whole": times["body_update"] / times["whole_step"],
    }
    print(f"device: {record['device']} ({device}), warp {wp.__version__}")
    print(f"grid {nx}x{nx}x{nz}, {count} cylinders d=12 l/d=4, {sim.markers.n_markers} markers, setup {setup:.1f} s")
    for k, v in record["ms"].items():
        print(f"  {k:20s} {v:8.3f} ms")
    print_kernels(kernels, "a whole step")
    print(f"IB stage / lattice step: {100 * record['ib_over_lattice']:.1f} %  (target <= 50 %)")
    print(f"body update / whole step: {100 * record['body_update_over_whole']:.1f} %  (target <= 15 %)")
    with open(args.json, "w") as fh:
        json.dump(record, fh, indent=2)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
