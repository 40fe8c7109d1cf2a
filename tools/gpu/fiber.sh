#!/usr/bin/env bash
# GPU runs of the fiber model: its CUDA tests, the settling study (Figs. 5-6) and the micro
# channel (Fig. 7). Run from the repository root on a CUDA machine with warp, numpy and h5py
# (usd-core is not needed; without matplotlib the studies write their JSON and skip the PNGs):
#
#     OUT=/some/folder tools/gpu/fiber.sh [part ...]
#
# Parts (default: all, in this order), each written to fit one 10-minute command, each writing
# under "$OUT" and printing its tables:
#   tests        the fiber, deformed-marker and micro-channel tests on cuda:0 only   ~2-3 min
#                (first CUDA compile included)
#   settling-12  d = 12, sigma 0.5 1 2 5 50, the rod and the linear beam side by side:
#                10 runs of 50 000 steps; a rigid run of the same scene took 53 s on an
#                H100 (docs/particles.md), so ~5-9 min
#   settling-16  d = 16, sigma 0.5 1 2 5 50, the rod only: 5 runs of 88 889 steps, 104 s
#                each for the rigid run (docs/particles.md), so ~6-9 min
#   channel-16   the micro channel at d = 16, chi 1e-4 ... 1e-1 (10 values), each run until
#                steady: the d = 4 CPU sweep took 286 W^2/nu in all (docs/microchannel.md), at d = 16
#                (W^2/nu = 4332 steps) ~1.2 M steps, ~4-8 min at 0.2-0.4 ms a step (502 550
#                cells, launch-bound)
#   channel-24   the same at d = 24 (W^2/nu = 9408 steps, 1.7 M cells): ~2.7 M steps,
#                ~18-30 min, beyond one command's limit: run it with time to spare (the JSON is
#                written after every chi, so a sweep cut short keeps what it finished)
set -euo pipefail

: "${OUT:?set OUT to the folder the results go to}"
mkdir -p "$OUT"
parts=("$@")
if [ ${#parts[@]} -eq 0 ]; then
    parts=(tests settling-12 settling-16 channel-16)
fi

for part in "${parts[@]}"; do
    start=$(date +%s)
    case "$part" in
        tests)
            if ! python -m pytest -q -k cuda tests/test_fiber.py tests/test_deformed_markers.py \
                tests/test_microchannel.py 2>&1 | tee "$OUT/fiber_tests.txt"; then
                echo "fiber.sh tests: FAILED (see $OUT/fiber_tests.txt); going on with the studies"
            fi
            ;;
        settling-12)
            python tools/settling_study.py --device cuda:0 --d 12 --sigma 0.5 1 2 5 50 --bending rod linear \
                --out "$OUT/settling_d12" 2>&1 | tee "$OUT/settling_d12.txt"
            ;;
        settling-16)
            python tools/settling_study.py --device cuda:0 --d 16 --sigma 0.5 1 2 5 50 --bending rod \
                --out "$OUT/settling_d16" 2>&1 | tee "$OUT/settling_d16.txt"
            ;;
        channel-16 | channel-24)
            d=${part#channel-}
            python tools/microchannel_study.py --device cuda:0 --d "$d" --out "$OUT/microchannel_d$d" \
                2>&1 | tee "$OUT/microchannel_d$d.txt"
            ;;
        *)
            echo "unknown part '$part'; choose tests, settling-12, settling-16, channel-16, channel-24" >&2
            exit 2
            ;;
    esac
    echo "fiber.sh $part: $(($(date +%s) - start)) s"
done
