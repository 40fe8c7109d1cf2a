#!/usr/bin/env bash
# Speed against accuracy on the GPU, tools/tradeoff.py in two processes: the fixed sphere, the
# clamped fiber and the settling cylinder in the paper's 8d x 8d x 12d box (every preset at
# d = 8, 12, 16, the standard one at d = 24, each knob alone at d = 8), then the single-phase
# tank (every preset at d = 4, 6, 8, i.e. D = 57, 85, 113 cells, the standard one at the paper's
# d = 12, D = 170; each knob alone at d = 6). A problem starts no new run after its budget
# (150 s; 120 s the tank; most needed runs first; the sphere should need under a minute), so
# the job stays within about 12 minutes of an H100: the budgets, the last run each started
# (the longest, d = 24, about 1.5 minutes) and a minute of kernel compilation. These are
# estimates from the step counts (the largest run is 41 472 steps of a 10.6 M-cell box); no GPU
# has run the script yet. Needs CUDA, warp, numpy, h5py (no usd-core); writes $OUT/tradeoff.json
# and $OUT/tank/tradeoff.json (the records), tradeoff.png beside each and the runs' series,
# and prints each run and a table. Add the rows to the table `warpfib check` reads with:
#   python tools/tradeoff.py --merge $OUT/tradeoff.json $OUT/tank/tradeoff.json
set -euo pipefail
OUT="${OUT:-out}"
mkdir -p "$OUT"
python tools/tradeoff.py --device cuda:0 --problems sphere fiber settling --box paper \
    --d 8 12 16 --finest 24 --vary-at 8 --budget 150 --out "$OUT"
python tools/tradeoff.py --device cuda:0 --problems tank --d 4 6 8 --finest 12 --vary-at 6 \
    --budget 120 --out "$OUT/tank"
