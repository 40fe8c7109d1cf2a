#!/usr/bin/env bash
# The performance runs on one CUDA GPU, from the repository root; every result file goes to $OUT.
#   bench_lattice  every stream–collide variant, 256^3 periodic and the 251 x 251 x 240 walled tank, fp32/fp16
#   bench_ibm      the immersed-boundary stage of 411 rigid d = 12 cylinders against the lattice step
#   bench_tank     the tank step (411 flexible cylinders, contacts on): stages, kernels, launches, memory
#   sphere_drag    a fixed sphere at d = 6 and 12, tau = 0.75, one forcing iteration, against Sangani-Acrivos
#   pytest         the immersed-boundary and lattice tests on cuda:0
# Expected on an H100: about 5 minutes, a third of it compiling kernels (NVRTC, ~3 s a module).
set -euo pipefail
: "${OUT:?set OUT to the folder for the result files}"
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
python tools/bench_lattice.py --device cuda:0 --json "$OUT/bench_lattice.json" | tee "$OUT/bench_lattice.txt"
python tools/bench_ibm.py --device cuda:0 --json "$OUT/bench_ibm.json" | tee "$OUT/bench_ibm.txt"
python tools/bench_tank.py --device cuda:0 --json "$OUT/bench_tank.json" | tee "$OUT/bench_tank.txt"
python tools/sphere_drag.py --device cuda:0 --d 6 12 --json "$OUT/sphere_drag.json" | tee "$OUT/sphere_drag.txt"
# -k cuda: the cuda:0 cases of the device-parametrised tests, and test_fluid_cuda.py
python -m pytest -q -s -k cuda -p no:cacheprovider tests/test_immersed.py tests/test_lattice_flows.py \
    tests/test_lattice_variants.py tests/test_fluid_cuda.py 2>&1 | tee "$OUT/pytest.txt"
