#!/usr/bin/env bash
# The coupled step replayed as a CUDA graph, on one GPU, from the repository root (warp, numpy,
# h5py and pytest there; usd-core is not needed); every result file goes to $OUT:
#   pytest       the cuda:0 cases of tests/test_graph.py: replayed Simulation.advance() against
#                eager steps bit for bit (the flexible tiny tank with contacts and its impeller,
#                the channel at a held flow rate), a grown partner list captured anew, no
#                allocation while replaying, the device's impeller angle against the host's
#   bench_tank   the paper's tank load (411 flexible d = 12 cylinders, contacts on) in fp32,
#                without and with the impeller: kernel launches and host time per step eager and
#                replayed, the device time of the kernels, the lattice step alone and replayed
# Expected on an H100: about 6 minutes, 2 of them compiling kernels (NVRTC, ~3 s a module) and
# setting up the 411 cylinders (twice); an estimate, not a measurement.
set -euo pipefail
: "${OUT:?set OUT to the folder for the result files}"
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
status=0  # a failing test is reported at the end; the benchmarks still run
python -m pytest -q -s -k cuda -p no:cacheprovider tests/test_graph.py >"$OUT/pytest_graph.txt" 2>&1 || status=$?
cat "$OUT/pytest_graph.txt"
python tools/bench_tank.py --device cuda:0 --storage fp32 --json "$OUT/bench_tank_graph.json" | tee "$OUT/bench_tank_graph.txt"
python tools/bench_tank.py --device cuda:0 --storage fp32 --impeller --json "$OUT/bench_tank_graph_impeller.json" \
  | tee "$OUT/bench_tank_graph_impeller.txt"
exit $status
