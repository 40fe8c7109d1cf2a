#!/usr/bin/env bash
# The performance runs on one CUDA GPU, from the repository root; every result file goes to $OUT.
#
#     OUT=/some/folder tools/gpu/perf.sh [part ...]      (default: all parts, in this order)
#
#   lattice  tools/bench_lattice.py: both stream-collide kernels (branch, select), 256^3
#            periodic and the 251 x 251 x 240 walled tank, fp32 and fp16, beside the copy bandwidth
#   ibm      tools/bench_ibm.py: the immersed-boundary stage of 411 rigid d = 12 cylinders
#            against the lattice step
#   tank     tools/bench_tank.py --impeller: the paper's tank step (411 flexible d = 12
#            cylinders, contacts on, the impeller turning), fp32 and fp16: stages, kernels,
#            launches and host time eager and replayed, memory, against the lattice step
#   sphere   tools/sphere_drag.py: a fixed sphere at d = 6 and 12, tau = 0.75, one forcing
#            iteration, against Sangani-Acrivos
#   pytest   the immersed-boundary and lattice tests on cuda:0
# Expected on an H100 (estimates): lattice ~1 min (2 kernels x 2 grids x 2 storages, ~3 s of
# NVRTC a module), ibm ~1 min, tank ~3 min, sphere ~1 min: lattice + ibm in one 10-minute
# command, tank + sphere in another.
set -euo pipefail
: "${OUT:?set OUT to the folder for the result files}"
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
parts=("$@")
[ ${#parts[@]} -gt 0 ] || parts=(lattice ibm tank sphere pytest)

for part in "${parts[@]}"; do
    start=$(date +%s)
    case "$part" in
        lattice) python tools/bench_lattice.py --device cuda:0 --json "$OUT/bench_lattice.json" | tee "$OUT/bench_lattice.txt" ;;
        ibm) python tools/bench_ibm.py --device cuda:0 --json "$OUT/bench_ibm.json" | tee "$OUT/bench_ibm.txt" ;;
        tank) python tools/bench_tank.py --device cuda:0 --impeller --json "$OUT/bench_tank.json" | tee "$OUT/bench_tank.txt" ;;
        sphere) python tools/sphere_drag.py --device cuda:0 --d 6 12 --json "$OUT/sphere_drag.json" | tee "$OUT/sphere_drag.txt" ;;
        pytest)
            # -k cuda: the cuda:0 cases of the device-parametrised tests, and test_fluid_cuda.py
            python -m pytest -q -s -k cuda -p no:cacheprovider tests/test_immersed.py tests/test_lattice_flows.py \
                tests/test_lattice_variants.py tests/test_fluid_cuda.py 2>&1 | tee "$OUT/pytest.txt" ;;
        *) echo "unknown part '$part'; choose lattice, ibm, tank, sphere, pytest" >&2; exit 2 ;;
    esac
    echo "perf.sh $part: $(($(date +%s) - start)) s"
done
