"""Benchmark the stirred tank's step: every stage and every kernel against the lattice step.

    python tools/bench_tank.py [--device cuda:0] [--steps 20] [--storage fp32 fp16] [--json bench_tank.json]
                               [--small] [--impeller] [--break-strain EPS]

The paper's tank load: 411 flexible cylinders, l/d = 4, d = 12 cells, sigma = 50, contacts on,
placed at random (solids fraction 0.148) in the 251 x 251 x 240 walled box, Ar = 4.15,
gamma = 1.25, tau = 0.75. For each storage it times, with a device synchronisation around
each call: the lattice step of the same fluid (launched alone, and replayed as its graph of
two steps), each stage of a step (markers, immersed boundary, internal momentum, contacts,
bodies and bending) and the whole step, eager (Simulation.step) and replayed (Simulation.advance
with replay on: a captured pair of steps; on the CPU through Warp's CPU captures). Per step,
eager and replayed, it counts the launches (kernels, graphs) and the host time (how long the
call takes to return: launches are asynchronous, so on a GPU this is the host's own work); on
a GPU it adds the device time of every kernel of a step (CUDA events). It also states the
bytes a cell that the simulation's device arrays hold, and the immersed boundary's share of them.
--small: a 40 x 40 x 36 box with 12 cylinders of d = 6 (a CPU smoke test).
--impeller: with the paper's impeller (scenes/tank_l4.toml: D = 170 cells, its hub at
mid-height; --small: D = 27), turning from rest; the cylinders of the random placement that it
would cut are left out (warpfib.impeller.impeller_gaps), so fewer than 411 remain.
--break-strain EPS: the fibers break at a strain EPS (particles.break_strain: a body slot a
segment, the breakage stage timed too); 0.5 never breaks there, the cost of being able to.
"""

import argparse
import json
import time

import numpy as np
import warp as wp

from bench_ibm import (
    RANDOM_PLACEMENT,
    TANK_HEAD,
    kernel_breakdown,
    print_kernels,
)  # same directory: run as python tools/bench_tank.py
from bench_lattice import device_record, timed

from warpfib.impeller import impeller_gaps
from warpfib.scene import Scene
from warpfib.scene.overrides import assign
from warpfib.simulation import Simulation

# the flexible load on bench_ibm's tank: sigma = 50, contacts on, the storage asked for
FLEXIBLE = ("groups.sigma=50", "particles.rigid=false", "contacts.enabled=true")
IMPELLER = """
[impeller]
diameter = {D}
steps_per_revolution = 4000
blade_thickness = {b}
shaft_diameter = {shaft}
"""
FULL = {"nx": 251, "nz": 240, "d": 12, "count": 411, "D": 170.07, "b": 3.0, "shaft": 17.0}
SMALL = {"nx": 40, "nz": 36, "d": 6, "count": 12, "D": 27.0, "b": 2.0, "shaft": 3.0}


def held_bytes(root) -> dict:
    """Bytes of the distinct device arrays that warpfib objects reachable from root hold, by the
    shortest path to them (views of one allocation counted once), the Warp structs they hold
    included (their class is Warp's, its base the struct's warpfib class)."""
    seen, sizes, level = set(), {}, [(root, "sim")]
    for _ in range(6):  # breadth first: an array shared by two owners goes to the nearer one
        deeper = []
        for obj, path in level:
            if isinstance(obj, wp.array):
                key = (obj.ptr, obj.capacity)
                if obj.ptr is not None and key not in seen:
                    seen.add(key)
                    sizes[path] = obj.capacity
                continue
            if isinstance(obj, dict):
                items = obj.items()
            elif isinstance(obj, (list, tuple)):
                items = enumerate(obj)
            elif any(c.__module__.startswith("warpfib") for c in type(obj).__mro__) and hasattr(obj, "__dict__"):
                items = vars(obj).items()
            else:
                continue
            deeper += [(value, f"{path}.{name}") for name, value in items]
        level = deeper
    return sizes


def owners(held: dict, cells: int) -> dict:
    """held_bytes summed by the simulation's attribute that holds them, in bytes a cell."""
    by = {}
    for path, size in held.items():
        owner = path.split(".")[1]
        by[owner] = by.get(owner, 0.0) + size / cells
    return dict(sorted(by.items(), key=lambda kv: -kv[1]))


def launches_per_step(call, steps: int) -> dict:
    """Kernel launches (wp.launch, wp.launch_tiled) and graph launches (wp.capture_launch) of one
    call of `call`, which takes `steps` steps, per step."""
    counts = {"kernels": 0, "graphs": 0}
    originals = wp.launch, wp.launch_tiled, wp.capture_launch

    def counting(original, kind):
        def launch(*args, **kwargs):
            counts[kind] += 1
            return original(*args, **kwargs)

        return launch

    wp.launch, wp.launch_tiled, wp.capture_launch = (
        counting(f, kind) for f, kind in zip(originals, ("kernels", "kernels", "graphs"))
    )
    try:
        call()
    finally:
        wp.launch, wp.launch_tiled, wp.capture_launch = originals
    return {kind: n / steps for kind, n in counts.items()}


def host_ms(device, call, repeats: int, steps: int) -> float:
    """Median host time of one call of `call` (`steps` steps) until it returns, from an idle
    device, per step, in ms."""
    times = []
    for _ in range(repeats):
        wp.synchronize_device(device)
        t = time.perf_counter()
        call()
        times.append(time.perf_counter() - t)
    wp.synchronize_device(device)
    return 1e3 * float(np.median(times)) / steps


def tank_scene(sizes, storage, impeller: bool, break_strain=None) -> Scene:
    """The benchmark tank; with the impeller, the cylinders it would cut left out of the placement."""
    text = TANK_HEAD.format(**sizes) + RANDOM_PLACEMENT.format(**sizes)
    breaking = () if break_strain is None else (f"particles.break_strain={break_strain}",)
    for assignment in (f'fluid.storage="{storage}"', *FLEXIBLE, *breaking):
        text = assign(text, assignment)
    if not impeller:
        return Scene.from_text(text, name="tank_bench")
    stirred = text + IMPELLER.format(**sizes)
    p = Scene.from_text(stirred, name="tank_bench").particles
    clear = impeller_gaps(Scene.from_text(stirred).impeller, p) >= 0.0
    listed = "".join(
        f"[[particles.list]]\nposition = {x.tolist()}\naxis = {a.tolist()}\n"
        for x, a in zip(p.positions[clear], p.axes[clear])
    )
    return Scene.from_text(stirred.replace(f"count = {sizes['count']}\nseed = 1\n", "") + listed, name="tank_bench")


def bench_storage(args, sizes, storage) -> dict:
    t0 = time.perf_counter()
    scene = tank_scene(sizes, storage, args.impeller, args.break_strain)
    sim = Simulation(scene, args.device)
    setup = time.perf_counter() - t0
    device = sim.device
    sim.advance(3)  # compile and warm up every stage
    st, ib = sim.stages, sim.ib  # the forcing: the particles' markers and the impeller's at once
    stages = {
        "markers": st["markers"].apply,
        "immersed_boundary": st["forcing"].apply,
        "internal_momentum": st["inside"].apply,
        "contacts": st["contacts"].apply,
        "bodies_and_bending": lambda: [st[name].apply() for name in ("bending", "motion") if name in st],
    }
    if "breakage" in st:
        stages["breakage"] = st["breakage"].apply
    ms = {
        "lattice_step": 1e3 * timed(device, sim.fluid.step, args.steps),
        "lattice_step_replayed": 1e3 * timed(device, lambda: sim.fluid.advance(2), args.steps) / 2,
    }
    ms |= {name: 1e3 * timed(device, fn, args.steps) for name, fn in stages.items()}
    ms["whole_step"] = 1e3 * timed(device, sim.step, args.steps)
    eager = {
        "launches_per_step": launches_per_step(sim.step, 1),
        "host_ms_per_step": host_ms(device, sim.step, args.steps, 1),
    }
    kernels = kernel_breakdown(device, sim.step, 5)
    sim.replay.on = True  # also on the CPU: Warp replays CPU captures
    pair = lambda: sim.advance(2)  # noqa: E731  (one replay of the captured pair, captured at the first call)
    ms["whole_step_replayed"] = 1e3 * timed(device, pair, args.steps) / 2
    replayed = {
        "launches_per_step": launches_per_step(pair, 2),
        "host_ms_per_step": host_ms(device, pair, args.steps, 2),
    }
    stage_device = (
        {name: sum(kernel_breakdown(device, fn, 5).values()) for name, fn in stages.items()} if device.is_cuda else {}
    )
    held = held_bytes(sim)
    cells = sim.fluid.cells
    ib_bytes = sum(v for k, v in held.items() if k.startswith("sim.ib."))
    sim.check_diverged()
    contacts = sim.contacts
    record = {
        "storage": storage,
        "cylinders": sim.particles.count,
        "setup_s": setup,
        "markers": sim.markers.n_markers,
        "stencil_nodes": ib.nodes,
        "node_capacity": ib.node_capacity,
        "contact_points_listed": int(contacts.search.listed.numpy()[0]),  # at the last search
        "obstacle_neighbours": int(contacts.neighbours.count.numpy()[-1]) if contacts.obstacle is not None else 0,
        "ms": ms,
        "stage_device_ms": stage_device,
        "kernel_ms_per_step": kernels,
        "device_ms_per_step": sum(kernels.values()) if kernels else None,
        "eager": eager,
        "replayed": replayed,
        "step_over_lattice": ms["whole_step"] / ms["lattice_step"],
        "replayed_step_over_lattice": ms["whole_step_replayed"] / ms["lattice_step_replayed"],
        "ib_over_lattice": ms["immersed_boundary"] / ms["lattice_step"],
        "bytes_per_cell": sum(held.values()) / cells,
        "ib_bytes_per_cell": ib_bytes / cells,
        "bytes_per_cell_by_owner": owners(held, cells),
        "largest_arrays_MiB": {k: v / 2**20 for k, v in sorted(held.items(), key=lambda kv: -kv[1])[:12]},
    }
    return record


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--storage", nargs="+", default=["fp32", "fp16"], choices=["fp32", "fp16"])
    parser.add_argument("--json", default="bench_tank.json")
    parser.add_argument("--small", action="store_true")
    parser.add_argument("--impeller", action="store_true", help="with the paper's impeller")
    parser.add_argument("--break-strain", type=float, default=None, help="particles.break_strain of the fibers")
    args = parser.parse_args()
    sizes = SMALL if args.small else FULL
    device = wp.get_device(args.device)
    record = {
        "tool": "bench_tank",
        **device_record(device),
        "grid": [sizes["nx"], sizes["nx"], sizes["nz"]],
        "impeller": args.impeller,
        "diameter": sizes["d"],
        "steps_per_timing": args.steps,
        "runs": [bench_storage(args, sizes, s) for s in args.storage],
    }
    print(f"device: {record['device']} ({device}), warp {wp.__version__}")
    stirred = f", the impeller D = {sizes['D']:g}" if args.impeller else ""
    print(
        f"grid {'x'.join(map(str, record['grid']))}, flexible cylinders d={sizes['d']} l/d=4 sigma=50, contacts on{stirred}"
    )
    for r in record["runs"]:
        print(
            f"{r['storage']}: {r['cylinders']} cylinders, {r['markers']} markers, {r['stencil_nodes']} stencil nodes (capacity {r['node_capacity']}), "
            f"{r['bytes_per_cell']:.1f} B/cell held: "
            + ", ".join(f"{k} {v:.1f}" for k, v in r["bytes_per_cell_by_owner"].items() if v >= 0.05)
        )
        print(
            f"  contacts: {r['contact_points_listed']} points listed at the last search, "
            f"{r['obstacle_neighbours']} bodies near the obstacle"
        )
        for name, v in r["ms"].items():
            device_ms = r["stage_device_ms"].get(name)
            extra = f"   device {device_ms:8.3f} ms" if device_ms is not None else ""
            print(f"  {name:20s} {v:8.3f} ms{extra}")
        for mode in ("eager", "replayed"):
            launches, host = r[mode]["launches_per_step"], r[mode]["host_ms_per_step"]
            print(
                f"  {mode:8s} per step: {launches['kernels']:g} kernel and {launches['graphs']:g} graph launches, "
                f"host time {host:.3f} ms"
            )
        if r["device_ms_per_step"] is not None:
            print(f"  device time of an eager step (its kernels' events) {r['device_ms_per_step']:.3f} ms")
        print(
            f"  whole step / lattice step {r['step_over_lattice']:.2f} eager, {r['replayed_step_over_lattice']:.2f} "
            f"replayed (both lattice steps as run alone and replayed); immersed boundary / lattice step "
            f"{100 * r['ib_over_lattice']:.1f} % (target <= 50 %)"
        )
        print_kernels(r["kernel_ms_per_step"], f"a whole {r['storage']} step")
    with open(args.json, "w") as fh:
        json.dump(record, fh, indent=2)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
