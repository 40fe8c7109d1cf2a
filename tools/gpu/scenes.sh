#!/usr/bin/env bash
# GPU checks of the scene refusals and the divergence check (about 2 minutes on an H100, most of
# it kernel compilation): the cost of Simulation.check_diverged against a lattice step on a 256^3
# periodic box (fp32, fp16), a diverging lid-driven cavity caught on the device, and the memory
# estimate against the card's free memory for a grid that fits and one that does not.
# Needs CUDA, warp, numpy, h5py; writes $OUT/scenes_gpu.json and prints what it measured.
set -euo pipefail
OUT="${OUT:-out}"
mkdir -p "$OUT"
python - "$OUT/scenes_gpu.json" <<'PY'
import json
import sys

import warp as wp

sys.path.insert(0, "tools")
from bench_lattice import timed

wp.config.log_level = wp.LOG_WARNING
from warpfib import preflight
from warpfib.scene import Scene
from warpfib.simulation import Simulation

DEVICE = "cuda:0"
record = {"device": wp.get_device(DEVICE).name}


def box(n, storage):
    return Scene.from_text(f"""
[domain]
size = [{n}, {n}, {n}]
faces = {{ x = "periodic", y = "periodic", z = "periodic" }}
[fluid]
tau = 0.8
storage = "{storage}"
[run]
steps = 1
""")


for storage in ("fp32", "fp16"):
    sim = Simulation(box(256, storage), DEVICE)
    sim.advance(20)
    step = timed(DEVICE, lambda: sim.advance(1), 100)
    check = timed(DEVICE, sim.check_diverged, 50)
    record[f"256^3 {storage}"] = {"step_ms": 1e3 * step, "check_ms": 1e3 * check, "check_per_100_steps": check / (100 * step)}
    print(f"256^3 {storage}: lattice step {1e3 * step:.3f} ms, divergence check {1e3 * check:.3f} ms "
          f"({100 * check / (100 * step):.2f} % of 100 steps)")
    del sim

cavity = Scene.from_text("""
[domain]
size = [8, 8, 3]
faces = { x = "wall", y = "wall", z = "periodic" }
wall_velocity = { "y+" = [0.4, 0.0, 0.0] }
[fluid]
tau = 0.501
[run]
steps = 300
""")
sim = Simulation(cavity, DEVICE)
caught = None
while sim.steps < 300 and caught is None:
    sim.advance(50)
    try:
        sim.check_diverged()
    except FloatingPointError as err:
        caught = str(err)
record["cavity"] = caught
print(f"cavity tau = 0.501, lid 0.4: {caught or 'NOT CAUGHT'}")

free = preflight.free_memory(wp.get_device(DEVICE))
record["free_bytes"] = free
for n in (600, 811):
    scene = box(n, "fp32")
    need = sum(preflight.memory_estimate(scene).values())
    record[f"{n}^3 fp32 estimate_bytes"] = need
    print(f"{n}^3 fp32 fluid: estimate {preflight.size(need)}, free {preflight.size(free)}: "
          f"{'fits' if need <= free else 'refused'}")
json.dump(record, open(sys.argv[1], "w"), indent=2)
PY
