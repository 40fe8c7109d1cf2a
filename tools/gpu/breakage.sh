#!/usr/bin/env bash
# Fibers breaking in the stirred tank (scenes/tank_l4_d8.toml at sigma = 5), one part per call,
# each leg at most BUDGET [540] seconds (stopped with a checkpoint, continued by the next call):
#
#   tools/gpu/breakage.sh strain   one leg of the unbroken run (REVS [20] revolutions from the
#                                  scene's random placement), then its fibers' strain percentiles
#                                  over the second half (tools/breakage_tank.py strain)
#   tools/gpu/breakage.sh run      one leg of the run that breaks at the unbroken run's 99th
#                                  percentile (REVS revolutions), then its bodies and length
#                                  distribution against tN (tools/breakage_tank.py lengths) and
#                                  `warpfib plot` (breakage.png)
#   tools/gpu/breakage.sh bench    tools/bench_tank.py --impeller, fp32, as it is and able to
#                                  break (--break-strain 0.5, never reached: the cost of the slots
#                                  and the breakage stage)
#
# The break run writes a row a revolution (its rows hold a row a body slot, 16 a fiber). Results
# go to "$OUT". The tank starts from rest, its fibers placed at random clear of the impeller. A
# leg's first minute or two go to compiling and building, and its stop to the checkpoint
# (0.34 GB at d = 8): a BUDGET of 420 s leaves a call of 600 s room for both. TINY=1: the same on the CPU at a tiny size (scenes/ci_tank.toml as rods of 4
# segments, REVS [0.2] revolutions), end to end in a minute:
#   TINY=1 OUT=runs/tiny/out tools/gpu/breakage.sh strain && TINY=1 OUT=runs/tiny/out tools/gpu/breakage.sh run
set -euo pipefail

TINY="${TINY:-0}"
OUT="${OUT:-out}"
if [ "$TINY" = 1 ]; then
  DEVICE="${DEVICE:-cpu}"; BUDGET="${BUDGET:-120}"; RUNS=runs/tiny; REVS="${REVS:-0.2}"
  SCENE=(scenes/ci_tank.toml --set particles.rigid=false --set particles.segments=4
         --set particles.bending_stiffness=200.0 --set impeller.clearance=13 --set output.interval=10
         --set output.checkpoint=60)  # the impeller raised clear of the upper fibers
  EVERY=10
else
  DEVICE="${DEVICE:-cuda:0}"; BUDGET="${BUDGET:-420}"; RUNS=runs; REVS="${REVS:-20}"
  SCENE=("$RUNS/tank_l4_d8_clear.toml" --set groups.sigma=5)
  EVERY=2667
fi
export REVS
mkdir -p "$OUT" "$RUNS"
if [ "$TINY" != 1 ] && [ ! -f "${SCENE[0]}" ]; then
  # the scene's random placement without the fibers the impeller would cut (389 of 411 stay):
  # the tank starts from rest without a bed, as tools/bench_tank.py --impeller does
  python - "${SCENE[0]}" <<'EOF'
import re, sys
from warpfib.impeller import impeller_gaps
from warpfib.scene import Scene
text = open("scenes/tank_l4_d8.toml").read()
scene = Scene.from_text(text)
p = scene.particles
clear = impeller_gaps(scene.impeller, p) >= 0.0
listed = "".join(f"[[particles.list]]\nposition = {x.tolist()}\naxis = {a.tolist()}\n" for x, a in zip(p.positions[clear], p.axes[clear]))
text = re.sub(r"\n(count|seed) = .*", "", text)
open(sys.argv[1], "w").write(text + listed)
EOF
fi
WARPFIB=(python -m warpfib.cli)

steps() {  # REVS revolutions of the scene's impeller
  python - "${SCENE[@]}" <<'EOF'
import os, sys
from warpfib.scene import Scene
from warpfib.scene.overrides import assign
text = open(sys.argv[1]).read()
for value in sys.argv[3::2]:
    text = assign(text, value)
print(round(float(os.environ["REVS"]) * Scene.from_text(text).impeller.steps_per_revolution))
EOF
}

leg() {  # run dir, scene options...: start or continue the run for BUDGET seconds
  local dir=$1 status=0 start
  shift
  start=$(date +%s)
  if [ -f "$dir/checkpoint.h5" ]; then
    timeout -s TERM "$BUDGET" "${WARPFIB[@]}" resume "$dir" --device "$DEVICE" --steps "$(steps)" --quiet || status=$?
  else
    timeout -s TERM "$BUDGET" "${WARPFIB[@]}" run "${SCENE[@]}" "$@" --out "$dir" --device "$DEVICE" --steps "$(steps)" \
      --quiet --overwrite || status=$?
  fi
  echo "leg of $dir in $(( $(date +%s) - start )) s (exit $status)"
  if [ "$status" -ne 0 ] && [ "$status" -ne 130 ] && [ "$status" -ne 124 ]; then return "$status"; fi
}

case "${1:-}" in
  strain)
    leg "$RUNS/strain_s5"
    python tools/breakage_tank.py strain "$RUNS/strain_s5" --json "$RUNS/strain_s5.json"
    cp "$RUNS/strain_s5.json" "$OUT/"
    ;;
  run)
    eps=$(python -c "import json; print(json.load(open('$RUNS/strain_s5.json'))['p99'])")
    echo "break_strain = $eps (the unbroken run's 99th percentile)"
    leg "$RUNS/break_s5" --set "particles.break_strain=$eps" --set "output.interval=$EVERY"
    python tools/breakage_tank.py lengths "$RUNS/break_s5" --json "$OUT/break_s5.json"
    "${WARPFIB[@]}" plot "$RUNS/break_s5" >/dev/null && cp "$RUNS/break_s5/plots/breakage.png" "$OUT/" || true
    ;;
  bench)
    small=(); [ "$TINY" = 1 ] && small=(--small --steps 2)
    python tools/bench_tank.py --device "$DEVICE" --impeller --storage fp32 "${small[@]}" --json "$OUT/bench_tank.json"
    python tools/bench_tank.py --device "$DEVICE" --impeller --storage fp32 "${small[@]}" --break-strain 0.5 \
      --json "$OUT/bench_tank_breakable.json"
    ;;
  *) sed -n '2,21p' "$0"; exit 2 ;;
esac
