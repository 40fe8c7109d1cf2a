"""Benchmark the contact stage on a packed bed of the tank against the lattice step.

    python tools/bench_contacts.py [--device cuda:0] [--steps 50] [--gap 0.6] [--json bench_contacts.json] [--small]

411 cylinders, l/d = 4, d = 12 cells, in the 251 x 251 x 240 walled tank, stacked at the
bottom in layers of parallel cylinders (alternate layers turned by 90 degrees) with a surface
gap of --gap cells between neighbours and to the floor: a stand-in for a settled bed in which
every cylinder has lubrication (and, below delta0 = 0.5, elastic) contacts. Times, with a
device synchronisation around each: the lattice step of the same fluid, one contact search
(capsule pre-check, marker selection, hash-grid build, pair search, Table 2 forces, wall
contacts, per-segment sums), the contact stage of a step (that search, then for each further
body sub-step the contacting bodies' markers moved and the forces of the listed pairs) and the
whole step; on a GPU the device time of each kernel of the contact stage.
Target (issue 6): the contact stage <= 25 % of the lattice step.
--small: a 63 x 63 x 60 box with a few cylinders (a CPU smoke test).
"""

import argparse
import json
import time

import warp as wp

from bench_ibm import TANK_HEAD, kernel_breakdown, print_kernels  # same directory: run as python tools/bench_contacts.py
from bench_lattice import device_record, timed

from warpfib.scene import Scene
from warpfib.simulation import CONTACT_SUBSTEPS, Simulation

def bed(nx: int, d: float, count: int, gap: float) -> list:
    """Centres and axes of `count` cylinders stacked in layers from the floor up."""
    # Along a row the ends keep d + gap apart: the scene's overlap check treats the cylinders
    # as capsules (axis segment + d/2), so closer ends would count as overlapping.
    pitch, row_pitch = d + gap, 4 * d + d + gap
    poses, layer = [], 0
    while len(poses) < count:
        z = gap + d / 2 + layer * pitch
        across = int((nx - gap) // pitch)
        along = int((nx - gap) // row_pitch)
        for i in range(along):
            for j in range(across):
                a = gap + row_pitch * i + row_pitch / 2
                b = gap + pitch * j + d / 2
                poses.append(((a, b, z), (1, 0, 0)) if layer % 2 == 0 else ((b, a, z), (0, 1, 0)))
        layer += 1
    return poses[:count]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--gap", type=float, default=0.6, help="surface gap between neighbours, cells (> 0)")
    parser.add_argument("--json", default="bench_contacts.json")
    parser.add_argument("--small", action="store_true")
    args = parser.parse_args()
    wp.config.quiet = True
    nx, nz, d, count = (63, 60, 6, 12) if args.small else (251, 240, 12, 411)
    text = TANK_HEAD.format(nx=nx, nz=nz, d=d)
    for (x, y, z), axis in bed(nx, d, count, args.gap):
        text += f"[[particles.list]]\nposition = [{x}, {y}, {z}]\naxis = {list(map(float, axis))}\n"
    text += "[forcing]\nmarker_spacing = 0.5\n[run]\nsteps = 1\n"
    t0 = time.perf_counter()
    sim = Simulation(Scene.from_text(text, name="bed_bench"), args.device)
    setup = time.perf_counter() - t0
    device = sim.device
    sim.advance(2)

    c, pose = sim.contacts, (sim.bodies.position32, sim.bodies.quat32, sim.fluid.wall_velocity)

    def contact_stage():
        """A step's contact work: the search and forces, then the sub-steps' marker moves and forces."""
        c.compute(*pose)
        for _ in range(CONTACT_SUBSTEPS - 1):
            sim._place_markers(c.near)
            c.compute(*pose, search=False)

    times = {
        "lattice_step": timed(device, sim.fluid.step, args.steps),
        "search": timed(device, lambda: c.compute(*pose), args.steps),
        "contacts": timed(device, contact_stage, args.steps),
        "whole_step": timed(device, sim.step, args.steps),
    }
    kernels = kernel_breakdown(device, contact_stage, 10)
    diagnostics = sim.contacts.diagnostics()
    record = {
        "tool": "bench_contacts",
        **device_record(device),
        "grid": [nx, nx, nz],
        "cylinders": count,
        "markers": sim.markers.n_markers,
        "gap": args.gap,
        "pairs": diagnostics.pairs,
        "active_pairs": diagnostics.active_pairs,
        "wall_contacts": diagnostics.wall_contacts,
        "setup_s": setup,
        "ms": {k: 1e3 * v for k, v in times.items()},
        "kernel_ms_per_step": kernels,
        "contacts_over_lattice": times["contacts"] / times["lattice_step"],
    }
    print(f"device: {record['device']} ({device}), warp {wp.__version__}")
    print(f"grid {nx}x{nx}x{nz}, {count} cylinders d={d} l/d=4 in a bed (gap {args.gap}), {sim.markers.n_markers} markers")
    print(f"pairs listed (search reach incl. skin) {diagnostics.pairs}, with force {diagnostics.active_pairs}, wall contacts {diagnostics.wall_contacts}")
    for k, v in record["ms"].items():
        print(f"  {k:13s} {v:8.3f} ms")
    print_kernels(kernels, "the contact stage")
    print(f"contacts / lattice step: {100 * record['contacts_over_lattice']:.1f} %  (target <= 25 %)")
    with open(args.json, "w") as fh:
        json.dump(record, fh, indent=2)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
