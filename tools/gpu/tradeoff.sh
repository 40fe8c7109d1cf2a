#!/usr/bin/env bash
# Speed against accuracy on the GPU: tools/tradeoff.py in one process, the fixed sphere, the
# clamped fiber and the settling cylinder in the paper's 8d x 8d x 12d box; every preset at
# d = 8, 12, 16 and the standard one at d = 24, each knob alone at d = 8. A problem starts no new
# run after 210 s (most needed runs first; the sphere needs about one minute), so the whole job
# stays within about 12 minutes of an H100: three budgets, the last run of each, and a minute of
# kernel compilation. Needs CUDA, warp, numpy, h5py (no usd-core); writes $OUT/tradeoff.json
# (the record), $OUT/tradeoff.png and the runs' series, and prints each run and a table.
# Add its rows to the table `warpfib check` reads with:
#   python tools/tradeoff.py --merge $OUT/tradeoff.json
set -euo pipefail
OUT="${OUT:-out}"
mkdir -p "$OUT"
python tools/tradeoff.py --device cuda:0 --problems sphere fiber settling --box paper \
    --d 8 12 16 --finest 24 --vary-at 8 --budget 210 --out "$OUT"
