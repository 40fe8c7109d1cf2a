#!/usr/bin/env bash
# The contact runs on one CUDA GPU, from the repository root; every result file goes to $OUT.
#   bench_contacts  the contact stage of 411 rigid d = 12 cylinders in the 251 x 251 x 240 tank,
#                   suspended (random, solids fraction 0.148) and packed (a bed, 0.6 cells apart),
#                   against the lattice step of the same run; eager and replayed as a CUDA graph
#   pytest          the contact tests and the 20-cylinder bed on cuda:0 (the device-parametrised cases)
# Expected on an H100: about 5 minutes, most of it compiling kernels and building the two scenes.
set -euo pipefail
: "${OUT:?set OUT to the folder for the result files}"
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv | tee "$OUT/card.txt"
python tools/bench_contacts.py --device cuda:0 --json "$OUT/bench_contacts.json" | tee "$OUT/bench_contacts.txt"
# -k cuda: the cuda:0 cases of the device-parametrised tests (tests/conftest.py runs every device Warp offers)
python -m pytest -q -s -k cuda -p no:cacheprovider tests/test_contacts.py tests/test_bed.py 2>&1 | tee "$OUT/pytest_contacts.txt"
