"""Benchmark the slab decomposition: strong and weak scaling of the lattice step and of the tank step.

    mpiexec -n R python tools/bench_mpi.py [--device cuda] [--steps 20] [--storage fp32]
                                           [--processes 1 2 4] [--json bench_mpi.json] [--small]

Every count of processes P in --processes (at most R; default 1, 2, 4, ... and R) is measured in
this one job, on the first P ranks (the others wait), so the efficiencies compare runs of the
same job on the same devices:
  strong   the tank grid (251 x 251 x 240, walls all round) split into P slabs;
  weak     P tank grids stacked along z (251 x 251 x 240 P), one a process;
each for the lattice step (SlabFluid.step: stream–collide and the halo exchange) and for the
whole step of the paper's tank load (tools/bench_tank.py: 411 flexible d = 12 cylinders a tank,
contacts on; P x 411 in the weak case). It reports the milliseconds a step (the slowest process),
MLUPS of the whole grid and per process, and the parallel efficiency against P = 1:
MLUPS_P / (P MLUPS_1) strong, MLUPS_P / (P MLUPS_1) weak likewise (the grid grows with P).
With CUDA devices the lattice is timed with the halo staged through host memory and, where the
MPI is CUDA-aware, device to device. --device as for warpfib run (cuda: each process the GPU of
its rank on its node; cuda:0: all on one). --small: a 40 x 40 x 36 tank with 12 d = 6 cylinders
(a CPU smoke test).
"""

import argparse
import json
import time

import numpy as np
import warp as wp
from bench_lattice import device_record  # same directory: run as python tools/bench_lattice.py
from bench_tank import FULL, SMALL, tank_scene
from mpi4py import MPI

from warpfib.fluid import LatticeConfig
from warpfib.parallel.comm import SlabComm, World, cuda_aware
from warpfib.parallel.fluid import SlabFluid
from warpfib.parallel.simulation import SlabSimulation
from warpfib.parallel.slab import neighbours, slab_block

WALLS = {f: "wall" for f in ("x-", "x+", "y-", "y+", "z-", "z+")}


def timed(world: World, device, fn, steps: int) -> float:
    """Seconds a call of fn on the slowest process (after a warm-up call)."""
    fn()
    wp.synchronize_device(device)
    world.comm.Barrier()
    t0 = time.perf_counter()
    for _ in range(steps):
        fn()
    wp.synchronize_device(device)
    return world.comm.allreduce((time.perf_counter() - t0) / steps, op=MPI.MAX)


def lattice_case(world, device, shape, storage, steps, direct) -> float:
    config = LatticeConfig(shape=shape, tau=0.75, storage=storage, faces=WALLS)
    block = slab_block(shape, config.periodic, world.size, world.rank)
    comm = SlabComm(world, *neighbours(world.rank, world.size, False), device)
    comm.direct = direct
    fluid = SlabFluid(config, block, comm, device)
    return timed(world, device, fluid.step, steps)


def tank_case(world, device, sizes, stacked, storage, steps) -> float:
    scene = tank_scene(
        sizes | {"nz": sizes["nz"] * stacked, "count": sizes["count"] * stacked}, storage, impeller=False
    )
    sim = SlabSimulation(scene, device, world)
    sim.advance(2)  # compile and warm up every stage
    return timed(world, device, sim.step, steps)


def measure(world, device, args, sizes) -> list:
    """The cases of this many processes (world.size), as records."""
    p, shape = world.size, (sizes["nx"], sizes["nx"], sizes["nz"])
    transfers = {"host": False}
    if device.is_cuda and cuda_aware():
        transfers["device"] = True
    if not device.is_cuda:
        transfers = {"cpu": True}
    records = []
    for storage in args.storage:
        for scaling, grid in (("strong", shape), ("weak", (*shape[:2], shape[2] * p))):
            for transfer, direct in transfers.items():
                seconds = lattice_case(world, device, grid, storage, args.steps, direct)
                records.append(
                    {
                        "case": "lattice",
                        "scaling": scaling,
                        "storage": storage,
                        "transfer": transfer,
                        "grid": list(grid),
                        "seconds": seconds,
                    }
                )
            if not args.lattice_only:
                seconds = tank_case(world, device, sizes, 1 if scaling == "strong" else p, storage, args.steps)
                records.append(
                    {
                        "case": "tank",
                        "scaling": scaling,
                        "storage": storage,
                        "transfer": "host" if device.is_cuda else "cpu",
                        "grid": list(grid),
                        "seconds": seconds,
                    }
                )
    for r in records:
        r["processes"] = p
        r["ms_per_step"] = 1e3 * r["seconds"]
        r["mlups"] = float(np.prod(r["grid"])) / r["seconds"] / 1e6
        r["mlups_per_process"] = r["mlups"] / p
    return records


def efficiencies(records: list):
    """Parallel efficiency of each record against P = 1 of the same case."""
    base = {(r["case"], r["scaling"], r["storage"], r["transfer"]): r for r in records if r["processes"] == 1}
    for r in records:
        one = base.get((r["case"], r["scaling"], r["storage"], r["transfer"]))
        r["efficiency"] = None if one is None else r["mlups"] / (r["processes"] * one["mlups"])


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--storage", nargs="+", default=["fp32"], choices=["fp32", "fp16"])
    parser.add_argument("--processes", type=int, nargs="+", default=None)
    parser.add_argument("--json", default="bench_mpi.json")
    parser.add_argument("--small", action="store_true")
    parser.add_argument("--lattice-only", action="store_true", help="leave out the tank step")
    args = parser.parse_args()
    everyone = MPI.COMM_WORLD
    counts = args.processes or sorted(
        {*(2**k for k in range(everyone.size.bit_length()) if 2**k <= everyone.size), everyone.size}
    )
    if max(counts) > everyone.size:
        raise SystemExit(
            f"--processes {max(counts)}: this job has {everyone.size}; start it with mpiexec -n {max(counts)}"
        )
    sizes = SMALL if args.small else FULL
    records = []
    for p in counts:
        part = everyone.Split(0 if everyone.rank < p else MPI.UNDEFINED, everyone.rank)
        if part != MPI.COMM_NULL:
            world = World(part)
            device = wp.get_device(world.device(args.device))
            found = measure(world, device, args, sizes)
            if world.root:
                records += found
            part.Free()
        everyone.Barrier()
    if everyone.rank:
        return
    efficiencies(records)
    record = {
        "tool": "bench_mpi",
        **device_record(device),
        "world": everyone.size,
        "mpi": MPI.Get_library_version().splitlines()[0],
        "cuda_aware": cuda_aware(),
        "steps_per_timing": args.steps,
        "records": records,
    }
    print(
        f"device: {record['device']} ({args.device or 'per rank'}), warp {wp.__version__}, {record['mpi']}, "
        f"CUDA-aware: {record['cuda_aware']}"
    )
    print(
        f"{'case':8s} {'scaling':7s} {'storage':7s} {'halo':6s} {'P':>3s} {'grid':>15s} {'ms/step':>9s} {'MLUPS':>9s} "
        f"{'per proc':>9s} {'efficiency':>10s}"
    )
    for r in records:
        eff = "" if r["efficiency"] is None else f"{100 * r['efficiency']:.1f} %"
        print(
            f"{r['case']:8s} {r['scaling']:7s} {r['storage']:7s} {r['transfer']:6s} {r['processes']:3d} "
            f"{'x'.join(map(str, r['grid'])):>15s} {r['ms_per_step']:9.3f} {r['mlups']:9.1f} {r['mlups_per_process']:9.1f} "
            f"{eff:>10s}"
        )
    with open(args.json, "w") as fh:
        json.dump(record, fh, indent=2)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
