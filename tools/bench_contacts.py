"""Benchmark the contact stage in the tank, suspended and packed, against the lattice step.

    python tools/bench_contacts.py [--device cuda:0] [--steps 50] [--gap 0.6] [--json bench_contacts.json] [--small]

411 rigid cylinders, l/d = 4, d = 12 cells, in the 251 x 251 x 240 walled tank, two cases:
  suspended  placed at random (solids fraction 0.148): few bodies near each other;
  bed        stacked at the bottom in layers of parallel cylinders (alternate layers turned by 90
             degrees) with a surface gap of --gap cells between neighbours and to the floor: a
             stand-in for a settled bed in which every cylinder has lubrication (and, below
             delta0 = 0.5, elastic) contacts.
Per case, each timed with a device synchronisation around it: the lattice step of the same
fluid; the contact stage of a step (compute, then for each further body sub-step the near
bodies' markers moved and the forces of the listed pairs) without a search (what the schedule
decides for bodies at rest, as in most steps) and with one (forced, the worst case); one
search alone; one force evaluation; the whole step. On a GPU also: the same two stages
captured as CUDA graphs and replayed (the stage reads nothing back, so it captures; this is
its device time without Python's launch cost) and the device time of each kernel of the stage
with a search. The partner list is sized by a host read after the warm-up, as outputs do.
Targets: the contact stage <= 25 % of the lattice step in the suspended tank, <= 100 % in the bed.
--small: a 63 x 63 x 60 box with a few d = 6 cylinders (a CPU smoke test).
"""

import argparse
import json
import time

import warp as wp

from bench_ibm import (
    RANDOM_PLACEMENT,
    TANK_HEAD,
    kernel_breakdown,
    print_kernels,
)  # same directory: run as python tools/bench_contacts.py
from bench_lattice import device_record, timed

from warpfib.scene import Scene
from warpfib.coupling import CONTACT_SUBSTEPS
from warpfib.simulation import Simulation

TARGETS = {"suspended": 0.25, "bed": 1.0}  # contact stage / lattice step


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


def scene_text(case: str, nx: int, nz: int, d: float, count: int, gap: float) -> str:
    text = TANK_HEAD.format(nx=nx, nz=nz, d=d)
    if case == "suspended":
        return text + RANDOM_PLACEMENT.format(count=count)
    for (x, y, z), axis in bed(nx, d, count, gap):
        text += f"[[particles.list]]\nposition = [{x}, {y}, {z}]\naxis = {list(map(float, axis))}\n"
    return text + "[forcing]\nmarker_spacing = 0.5\n[run]\nsteps = 1\n"


def graph_timed(device, fn, repeats):
    """Seconds per replay of fn captured as a CUDA graph (None on the CPU)."""
    if not device.is_cuda:
        return None
    fn()
    with wp.ScopedCapture(device=device) as capture:
        fn()
    return timed(device, lambda: wp.capture_launch(capture.graph), repeats)


def bench_case(case: str, text: str, device, steps: int) -> dict:
    t0 = time.perf_counter()
    sim = Simulation(Scene.from_text(text, name=f"contacts_{case}"), device)
    setup = time.perf_counter() - t0
    device = sim.device
    sim.advance(2)  # compile, warm up, first search
    sim.contacts.diagnostics()  # the host read of an output: grows the partner list to what the search needed
    sim.advance(1)  # a search into the grown list
    c, b, walls = sim.contacts, sim.bodies, sim.fluid.wall_velocity

    def stage(search):
        def run():
            c.compute(b.pose, walls, search=search)
            for _ in range(CONTACT_SUBSTEPS - 1):
                sim.stages["markers"].place(c.near)
                c.forces(b.pose, walls)

        return run

    times = {
        "lattice_step": timed(device, sim.fluid.step, steps),
        "stage": timed(device, stage(None), steps),
        "stage_searching": timed(device, stage(True), steps),
        "search": timed(device, lambda: c._search(b.pose, True), steps),
        "forces": timed(device, lambda: c.forces(b.pose, walls), steps),
        "whole_step": timed(device, sim.step, steps),
    }
    graphs = {}
    for name, search in (("stage_graph", None), ("stage_searching_graph", True)):
        try:
            graphs[name] = graph_timed(device, stage(search), steps)
        except Exception as err:  # a capture that fails is a finding to report, not a reason to lose the rest
            graphs[name] = None
            print(f"  {name}: capture failed: {err}")
    times |= {k: v for k, v in graphs.items() if v is not None}
    kernels = kernel_breakdown(device, stage(True), 10)
    diagnostics = c.diagnostics()
    lattice = times["lattice_step"]
    return {
        "case": case,
        "cylinders": sim.particles.count,
        "markers": sim.markers.n_markers,
        "skin": c.skin,
        "search_reach": c.reach,
        "pairs": diagnostics.pairs,
        "active_pairs": diagnostics.active_pairs,
        "wall_contacts": diagnostics.wall_contacts,
        "partner_list_entries": c.capacity,
        "setup_s": setup,
        "ms": {k: 1e3 * v for k, v in times.items()},
        "kernel_ms_per_stage": kernels,
        "over_lattice": {k: v / lattice for k, v in times.items() if k.startswith("stage")},
        "target": TARGETS[case],
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--gap", type=float, default=0.6, help="surface gap between neighbours in the bed, cells (> 0)")
    parser.add_argument("--json", default="bench_contacts.json")
    parser.add_argument("--small", action="store_true")
    args = parser.parse_args()
    wp.config.quiet = True
    device = wp.get_device(args.device)
    nx, nz, d, counts = (
        (63, 60, 6, {"suspended": 6, "bed": 12}) if args.small else (251, 240, 12, {"suspended": 411, "bed": 411})
    )
    print(f"device: {device_record(device)['device']} ({device}), warp {wp.__version__}")
    cases = {}
    for case, count in counts.items():
        r = cases[case] = bench_case(case, scene_text(case, nx, nz, d, count, args.gap), device, args.steps)
        print(
            f"{case}: grid {nx}x{nx}x{nz}, {count} cylinders d={d} l/d=4, {r['markers']} markers, "
            f"skin {r['skin']:.3f}, search reach {r['search_reach']:.3f}"
        )
        print(
            f"  pairs listed {r['pairs']}, with force {r['active_pairs']}, wall contacts {r['wall_contacts']}, "
            f"partner list {r['partner_list_entries']} entries"
        )
        for k, v in r["ms"].items():
            print(f"  {k:22s} {v:8.3f} ms")
        print_kernels(r["kernel_ms_per_stage"], f"the {case} contact stage with a search")
        for k, v in r["over_lattice"].items():
            print(f"  {k:22s} {100 * v:7.1f} % of the lattice step  (target <= {100 * r['target']:.0f} %)")
    record = {"tool": "bench_contacts", **device_record(device), "gap": args.gap, "steps": args.steps, "cases": cases}
    with open(args.json, "w") as fh:
        json.dump(record, fh, indent=2)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
