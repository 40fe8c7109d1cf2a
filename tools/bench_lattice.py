"""Benchmark the fused D3Q19 stream–collide step against the device's copy bandwidth.

    python tools/bench_lattice.py [--device cuda:0] [--steps 200] [--json out.json] [--small]
                                  [--streams branch select]

For each case (256^3 periodic box, 251 x 251 x 240 tank with walls all round; fp32 and fp16
storage) and each stream–collide kernel (warpfib.fluid.STREAMS, each at its own block size; both
give the same populations) it prints MLUPS, the effective bandwidth (bytes per cell update:
2 x 19 x 4 = 152 in fp32, 76 in fp16), the ratio to the device-to-device copy bandwidth
measured in the same run, the speed-up over fp32's default kernel on the same grid, and the
device memory the fluid holds; then the fastest kernel of each case, beside the one the storage
runs by default (warpfib.fluid.STORAGE_STREAM). --small runs tiny grids (for a CPU smoke test).
"""

import argparse
import functools
import json
import platform
import time

import numpy as np
import warp as wp

from warpfib.fluid import STORAGE_STREAM, STREAMS, Fluid, LatticeConfig

WALLS = {f: "wall" for f in ("x-", "x+", "y-", "y+", "z-", "z+")}
BYTES_PER_CELL_UPDATE = {"fp32": 2 * 19 * 4, "fp16": 2 * 19 * 2}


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


def bench_case(device, name, shape, faces, storage, steps, stream):
    wp.synchronize_device(device)
    before = used_memory(device)
    config = LatticeConfig(shape, 0.6, "trt", storage, faces=faces, body_force=(1e-6, 0.0, 0.0))
    fluid = Fluid(config, device, stream)
    fluid.set_equilibrium()
    seconds = timed(device, functools.partial(fluid.advance, steps), 3) / steps
    wp.synchronize_device(device)
    held = used_memory(device) - before
    mlups = fluid.cells / seconds / 1e6
    finite = bool(np.isfinite(fluid.populations.numpy()[:, ::7, ::7, ::7]).all())
    del fluid  # free the device memory before the next case
    return {
        "case": name,
        "stream": stream,
        "block_dim": STREAMS[stream],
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
    parser.add_argument(
        "--streams",
        nargs="+",
        default=list(STREAMS),
        choices=list(STREAMS),
        help="stream–collide kernels to time [all]",
    )
    args = parser.parse_args()
    device = wp.get_device(args.device)
    scale = 8 if args.small else 1
    cases = [
        ("periodic", (256 // scale,) * 3, {}),
        ("tank", (251 // scale, 251 // scale, 240 // scale), WALLS),
    ]
    copy_bw = copy_bandwidth(device, (1 << 30) // scale**3)
    reference = STORAGE_STREAM["fp32"]
    streams = list(dict.fromkeys([reference, *args.streams]))  # fp32's default first: the reference
    rows = [
        bench_case(device, n, s, f, st, args.steps, k) for n, s, f in cases for st in ("fp32", "fp16") for k in streams
    ]
    by = {(r["case"], r["storage"], r["stream"]): r for r in rows}
    for r in rows:
        r["fraction_of_copy_bandwidth"] = r["effective_bandwidth_GBs"] * 1e9 / copy_bw
        r["speedup_vs_fp32"] = r["mlups"] / by[(r["case"], "fp32", reference)]["mlups"]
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
        "fastest": {
            k: {
                "stream": r["stream"],
                "mlups": r["mlups"],
                "speedup_vs_fp32": r["speedup_vs_fp32"],
                "default": STORAGE_STREAM[r["storage"]],
            }
            for k, r in best.items()
        },
    }
    print(f"device: {record['device']} ({device}), warp {wp.__version__}")
    print(f"device-to-device copy bandwidth: {copy_bw / 1e9:.0f} GB/s")
    head = f"{'case':9s} {'stream':6s} {'block':>5s} {'grid':>13s} {'store':>5s} {'ms/step':>8s} {'MLUPS':>7s} {'GB/s':>6s} {'of copy':>7s} {'vs fp32':>7s} {'MiB':>7s} {'B/cell':>6s}"
    print(head)
    for r in rows:
        grid = "x".join(map(str, r["shape"]))
        print(
            f"{r['case']:9s} {r['stream']:6s} {r['block_dim']:5d} {grid:>13s} {r['storage']:>5s} {r['ms_per_step']:8.3f} {r['mlups']:7.0f} "
            f"{r['effective_bandwidth_GBs']:6.0f} {100 * r['fraction_of_copy_bandwidth']:6.1f}% "
            f"{r['speedup_vs_fp32']:6.2f}x {r['device_memory_bytes'] / 2**20:7.0f} {r['device_bytes_per_cell']:6.1f}"
        )
    print(f"fastest kernel per case (speed-up over {reference} in fp32 on the same grid; the storage's default):")
    for key, r in best.items():
        default = STORAGE_STREAM[r["storage"]]
        print(
            f"  {key:14s} {r['stream']:6s} {r['mlups']:7.0f} MLUPS  {r['speedup_vs_fp32']:5.2f}x  (default {default})"
        )
    with open(args.json, "w") as fh:
        json.dump(record, fh, indent=2)
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
