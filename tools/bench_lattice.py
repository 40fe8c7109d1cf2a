"""Benchmark the fused D3Q19 stream–collide step against the device's copy bandwidth.

    python tools/bench_lattice.py [--device cuda:0] [--steps 200] [--json out.json] [--small]
                                  [--variants NAME ...]

For each case (256^3 periodic box, 251 x 251 x 240 tank with walls all round; fp32 and fp16
storage) and each kernel variant (warpfib.fluid.LatticeVariant: how links are streamed, the
row pitch of the population arrays, the block size; all give the same populations) it prints
MLUPS, the effective bandwidth (bytes per cell update: 2 x 19 x 4 = 152 in fp32, 76 in fp16),
the ratio to the device-to-device copy bandwidth measured in the same run, the speed-up over
the default variant in fp32 on the same grid, and the device memory the fluid holds; then the
fastest variant of each case. --small runs tiny grids (for a CPU smoke test).
"""

import argparse
import functools
import json
import platform
import time

import numpy as np
import warp as wp

from warpfib.fluid import Fluid, LatticeConfig, LatticeVariant

WALLS = {f: "wall" for f in ("x-", "x+", "y-", "y+", "z-", "z+")}
BYTES_PER_CELL_UPDATE = {"fp32": 2 * 19 * 4, "fp16": 2 * 19 * 2}
# Candidates for the walled fp16 grid: branch-free or check-free streaming, rows on 64-byte
# (fp16) / 128-byte (fp32) boundaries, other block sizes. "branch" is Fluid's default.
VARIANTS = {
    "branch": LatticeVariant(),
    "select": LatticeVariant(kernel="select"),
    "split": LatticeVariant(kernel="split"),
    "branch+pitch32": LatticeVariant(pitch=32),
    "select+pitch32": LatticeVariant(kernel="select", pitch=32),
    "split+pitch32": LatticeVariant(kernel="split", pitch=32),
    "split_pairs": LatticeVariant(kernel="split_pairs"),
    "split_pairs+pitch32": LatticeVariant(kernel="split_pairs", pitch=32),
    "branch+bounds4": LatticeVariant(min_blocks=4),
    "split_pairs+bounds3": LatticeVariant(kernel="split_pairs", min_blocks=3),
    "split_pairs+pitch32+bounds3": LatticeVariant(kernel="split_pairs", pitch=32, min_blocks=3),
    "branch+block128": LatticeVariant(block_dim=128),
    "branch+block512": LatticeVariant(block_dim=512),
}


def timed(device, fn, repeats):
    """Seconds per call of fn, timed on the device's stream."""
    fn()  # warm-up (compilation, graph capture)
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    wp.synchronize_device(device)
    return (time.perf_counter() - t0) / repeats


def copy_bandwidth(device, nbytes):
    """Device-to-device copy bandwidth in B/s (each byte read once and written once)."""
    n = nbytes // 4
    src = wp.zeros(n, dtype=wp.float32, device=device)
    dst = wp.empty(n, dtype=wp.float32, device=device)
    seconds = timed(device, lambda: wp.copy(dst, src), 20)
    return 2 * n * 4 / seconds


def device_record(device) -> dict:
    """What every benchmark record says of where it ran."""
    return {
        "device": device.name if device.is_cuda else platform.processor() or "cpu",
        "device_alias": str(device),
        "warp": wp.__version__,
    }


def used_memory(device):
    return wp.get_mempool_used_mem_current(device) if device.is_cuda else 0


def bench_case(device, name, shape, faces, storage, steps, variant="branch"):
    wp.synchronize_device(device)
    before = used_memory(device)
    config = LatticeConfig(shape, 0.6, "trt", storage, faces=faces, body_force=(1e-6, 0.0, 0.0))
    fluid = Fluid(config, device, VARIANTS[variant])
    fluid.set_equilibrium()
    seconds = timed(device, functools.partial(fluid.advance, steps), 3) / steps
    wp.synchronize_device(device)
    held = used_memory(device) - before
    mlups = fluid.cells / seconds / 1e6
    finite = bool(np.isfinite(fluid.populations.numpy()[:, ::7, ::7, ::7]).all())
    del fluid  # free the device memory before the next case
    return {
        "case": name,
        "variant": variant,
        "shape": list(shape),
        "storage": storage,
        "cells": int(np.prod(shape)),
        "ms_per_step": seconds * 1e3,
        "mlups": mlups,
        "bytes_per_cell_update": BYTES_PER_CELL_UPDATE[storage],
        "effective_bandwidth_GBs": mlups * 1e6 * BYTES_PER_CELL_UPDATE[storage] / 1e9,
        "device_memory_bytes": int(held),
        "device_bytes_per_cell": held / np.prod(shape),
        "finite": finite,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=None)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--json", default="bench_lattice.json")
    parser.add_argument("--small", action="store_true", help="tiny grids, for a smoke test on the CPU")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS), metavar="NAME",
                        help=f"variants to time [all]: {', '.join(VARIANTS)}")
    args = parser.parse_args()
    device = wp.get_device(args.device)
    scale = 8 if args.small else 1
    cases = [
        ("periodic", (256 // scale,) * 3, {}),
        ("tank", (251 // scale, 251 // scale, 240 // scale), WALLS),
    ]
    copy_bw = copy_bandwidth(device, (1 << 30) // scale**3)
    variants = list(dict.fromkeys(["branch", *args.variants]))  # the default first: the reference
    skipped = {}
    for v in variants:
        try:
            Fluid(LatticeConfig((3, 3, 3), 0.6), device, VARIANTS[v])
        except ValueError as err:  # e.g. launch bounds on a Warp without them
            skipped[v] = str(err)
            print(f"skipping {v}: {err}")
    variants = [v for v in variants if v not in skipped]
    rows = [bench_case(device, n, s, f, st, args.steps, v) for n, s, f in cases for st in ("fp32", "fp16") for v in variants]
    by = {(r["case"], r["storage"], r["variant"]): r for r in rows}
    for r in rows:
        r["fraction_of_copy_bandwidth"] = r["effective_bandwidth_GBs"] * 1e9 / copy_bw
        r["speedup_vs_fp32"] = r["mlups"] / by[(r["case"], "fp32", "branch")]["mlups"]
    best = {}
    for r in rows:
        key = f"{r['case']} {r['storage']}"
        if key not in best or r["mlups"] > best[key]["mlups"]:
            best[key] = r
    record = {
        "tool": "bench_lattice",
        **device_record(device),
        "steps_per_case": args.steps,
        "copy_bandwidth_GBs": copy_bw / 1e9,
        "cases": rows,
        "skipped_variants": skipped,
        "fastest": {k: {"variant": r["variant"], "mlups": r["mlups"], "speedup_vs_fp32": r["speedup_vs_fp32"]}
                    for k, r in best.items()},  # fmt: skip
    }
    print(f"device: {record['device']} ({device}), warp {wp.__version__}")
    print(f"device-to-device copy bandwidth: {copy_bw / 1e9:.0f} GB/s")
    head = f"{'case':9s} {'variant':19s} {'grid':>13s} {'store':>5s} {'ms/step':>8s} {'MLUPS':>7s} {'GB/s':>6s} {'of copy':>7s} {'vs fp32':>7s} {'MiB':>7s} {'B/cell':>6s}"
    print(head)
    for r in rows:
        grid = "x".join(map(str, r["shape"]))
        print(
            f"{r['case']:9s} {r['variant']:19s} {grid:>13s} {r['storage']:>5s} {r['ms_per_step']:8.3f} {r['mlups']:7.0f} "
            f"{r['effective_bandwidth_GBs']:6.0f} {100 * r['fraction_of_copy_bandwidth']:6.1f}% "
            f"{r['speedup_vs_fp32']:6.2f}x {r['device_memory_bytes'] / 2**20:7.0f} {r['device_bytes_per_cell']:6.1f}"
        )
    print("fastest variant per case (speed-up over the default variant in fp32 on the same grid):")
    for key, r in best.items():
        print(f"  {key:14s} {r['variant']:19s} {r['mlups']:7.0f} MLUPS  {r['speedup_vs_fp32']:5.2f}x")
    with open(args.json, "w") as fh:
        json.dump(record, fh, indent=2)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
