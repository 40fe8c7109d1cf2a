#!/usr/bin/env bash
# Stirred-tank runs on a CUDA machine (Derksen 2020, §5.3), one part per call, each printing what
# it measured and its wall time. Runs live in runs/ (kept while the machine stays up); what comes
# back is copied under "$OUT" (series, beds' bed.h5, plots, JSON; every file < 16 MB).
#
#   tools/gpu/tank.sh bed l4 d8        settle the bed of scenes/tank_l4_d8.toml (also l6; d12 for
#                                      the d = 12 scenes); stops itself after BUDGET seconds and
#                                      continues where it stopped when called again
#   tools/gpu/tank.sh single d8        single-phase Po at Re = 87 (D = 113; d12: D = 170), 20 revolutions
#   tools/gpu/tank.sh case l4 5 [REVS] sigma = 5 at l/d = 4, d = 8, from its bed, REVS revolutions
#                                      [10]; continues an earlier leg of the same run
#   tools/gpu/tank.sh cases [REVS]     the paper's cases at d = 8: sigma = 5, 15, 50, 150 (l/d = 4) and
#                                      50 (l/d = 6), REVS revolutions each [5]
#   tools/gpu/tank.sh energy           power against dissipation of the tiny tank at D = 12, 24, 48
#   tools/gpu/tank.sh study            tools/tank_study.py over every case run so far
#
# Expected H100 times, from the work counted on the CPU (scenes' cells, markers, steps; the
# lattice at the measured 18 GLUPS, the forcing at the first session's 1 ns a marker-step, ~50
# kernel launches a step with contacts at ~20 us each, and the flexible beam's host solve) --
# estimates, not measurements:
#   d = 8 tank step (4.46 M cells, 1.48 M particle + 55 k impeller markers): ~4 ms, so about
#   11 s a revolution (2667 steps); `cases 5` about 5 x 1 min plus start-up.
#   bed d8 (about 100 k steps to rest from a random start over the whole height): ~6-7 min each;
#   bed d12 (15.1 M cells, 3.5 M markers, ~150 k steps): ~20 min each, more than one call.
#   single d8: 53 k steps at ~0.5 ms, ~30 s; single d12: 80 k steps at ~1.3 ms, ~2 min.
#   energy: D = 48 is 23 k steps of 0.9 M cells, ~1 min with the host sums.
set -euo pipefail

OUT="${OUT:-out}"
DEVICE="${DEVICE:-cuda:0}"
BUDGET="${BUDGET:-540}"   # seconds a bed or case call runs before it checkpoints and stops
mkdir -p "$OUT" runs
WARPFIB=(python -m warpfib.cli)

scene_of() {  # l4|l6 d8|d12 -> scene file
  if [ "$2" = d12 ]; then echo "scenes/tank_$1.toml"; else echo "scenes/tank_$1_d8.toml"; fi
}

keep() {  # copy a file under $OUT if it is below 16 MB
  local size
  size=$(stat -c %s "$1")
  if [ "$size" -lt 16000000 ]; then cp "$1" "$OUT/$2"; else echo "not copied: $1 is $size bytes"; fi
}

timed() {  # run a command, print its wall time, return its exit status (130: stopped after BUDGET)
  local start status=0
  start=$(date +%s)
  "$@" || status=$?
  echo "wall time: $(( $(date +%s) - start )) s (exit $status)"
  return $status
}

po_table() {  # the per-revolution power numbers of a run
  python - "$1" <<'EOF'
import sys, h5py, numpy as np
with h5py.File(sys.argv[1] + "/series.h5") as f:
    s = f["series"]
    for r, po, pf, ps in zip(s["impeller_revolutions"], s["power_number"], s["power_number_fluid"], s["power_number_solids"]):
        print(f"revolution {r:7.2f}: Po {po:8.4f} (fluid {pf:8.4f}, solids {ps:8.4f})")
    if "position" in s:
        z = s["position"][:, :, 2].mean(axis=1)
        print("mean particle height z_p (cells) per output:", np.array2string(z, precision=2))
EOF
}

bed() {
  local scene dir status=0
  scene=$(scene_of "$1" "$2")
  dir="runs/bed_$1_$2"
  timed timeout -s TERM "$BUDGET" "${WARPFIB[@]}" bed "$scene" --out "$dir" --device "$DEVICE" --quiet || status=$?
  if [ -f "$dir/bed.h5" ]; then keep "$dir/bed.h5" "bed_$1_$2.h5"; fi
  if [ "$status" -ne 0 ]; then echo "bed $1 $2 not at rest yet (exit $status): call again to continue"; fi
}

single() {
  local scene dir
  if [ "$1" = d12 ]; then scene=scenes/tank_single.toml; else scene=scenes/tank_single_d8.toml; fi
  dir="runs/tank_single_$1"
  timed "${WARPFIB[@]}" run "$scene" --out "$dir" --device "$DEVICE" --quiet
  po_table "$dir"
  keep "$dir/series.h5" "tank_single_$1.h5"
}

case_run() {  # l4|l6 sigma revolutions
  local scene dir steps status=0
  scene=$(scene_of "$1" d8)
  dir="runs/tank_$1_d8_s$2"
  steps=$(( ${3:-10} * 2667 ))
  if [ ! -f "runs/bed_$1_d8/bed.h5" ]; then echo "no bed for $1 at d = 8: run tools/gpu/tank.sh bed $1 d8 first"; return 1; fi
  if [ -f "$dir/checkpoint.h5" ]; then
    timed timeout -s TERM "$BUDGET" "${WARPFIB[@]}" resume "$dir" --device "$DEVICE" --steps "$steps" --quiet || status=$?
  else
    timed timeout -s TERM "$BUDGET" "${WARPFIB[@]}" run "$scene" --from-bed "runs/bed_$1_d8" --set "groups.sigma=$2" \
      --out "$dir" --device "$DEVICE" --steps "$steps" --quiet || status=$?
  fi
  if [ -f "$dir/series.h5" ]; then
    po_table "$dir"
    keep "$dir/series.h5" "tank_$1_d8_s$2.h5"
  fi
  if [ "$status" -ne 0 ]; then echo "case $1 sigma = $2 stopped before $steps steps (exit $status): call again to continue"; fi
}

study() {
  local runs
  runs=$(ls -d runs/tank_l?_d8_s* 2>/dev/null || true)
  if [ -z "$runs" ]; then echo "no case runs yet"; return 0; fi
  # shellcheck disable=SC2086
  timed python tools/tank_study.py $runs --out "$OUT/tank_study"
}

part="${1:-}"
shift || true
case "$part" in
  bed) bed "$@" ;;
  single) single "$@" ;;
  case) case_run "$@" ;;
  cases)
    for sigma in 5 15 50 150; do case_run l4 "$sigma" "${1:-5}"; done
    case_run l6 50 "${1:-5}"
    study
    ;;
  energy) timed python tools/tank_energy.py --device "$DEVICE" --scale 1 2 4 --json "$OUT/tank_energy.json" ;;
  study) study ;;
  *) sed -n '2,27p' "$0"; exit 2 ;;
esac
