#!/usr/bin/env bash
# Stirred-tank runs (Derksen 2020, §4-§5.3), one part per call. A run longer than one call goes
# in legs: each leg runs at most BUDGET seconds [540], stops with a checkpoint (SIGTERM) and the
# next call of the same part continues it; every leg prints what it measured. Runs live in
# runs/ (kept while the machine stays up); what comes back goes under "$OUT": each series below
# 16 MB as one self-contained file (warpfib.io.hdf5.export), beds' bed.h5, figures and JSON.
#
#   tools/gpu/tank.sh beds              settle the beds of the l/d = 4 and 6 scenes at d = 8, one leg
#                                       of the first not at rest (bed l4 d12: the d = 12 bed)
#   tools/gpu/tank.sh bed l4|l6 d8|d12  one leg of that bed
#   tools/gpu/tank.sh grid              single-phase Po at D = 113, 170, 227 (Re = 87, 20 revolutions
#                                       each): one leg of the run furthest behind, then
#                                       tools/tank_grid.py (observed order, Richardson estimate)
#   tools/gpu/tank.sh cases             the paper's five cases at d = 8 (sigma = 5, 15, 50, 150 at
#                                       l/d = 4; 50 at l/d = 6), each to its scene's 150 revolutions
#                                       (REVS to change): one leg of the case furthest behind in tN,
#                                       then tools/tank_study.py over all five
#   tools/gpu/tank.sh case l4 50 [d12]  one leg of one case; d12: sigma = 50 at d = 12 for the grid check
#   tools/gpu/tank.sh study             tools/tank_study.py over every case run so far (figures)
#   tools/gpu/tank.sh energy            power against dissipation of the tiny tank at D = 12, 24, 48
#
# TINY=1 runs every part end to end at a tiny size on DEVICE [cpu with TINY=1, else cuda:0]:
# the cases on scenes/ci_tank.toml (four d = 4 cylinders, D = 10, 16^3; l/d = 2.5 for "l6", the
# same box for "d12": the path, not the physics), REVS [2] revolutions a case, rows every 1/60
# revolution (a window needs 30 rows, 3 a block), steady windows of WINDOW [0.5] revolutions,
# legs of BUDGET [60] s; the grid on the single-phase tank scaled to D = 14.2, 21.3, 28.3
# (tools/tradeoff.py `Tank`), 4 revolutions, rows every 1/30 revolution, windows of 1. `all`
# runs every part (beds, cases, grid, the d = 12 bed and case) until done:
#   TINY=1 OUT=runs/tiny/out tools/gpu/tank.sh all
set -euo pipefail

TINY="${TINY:-0}"
OUT="${OUT:-out}"
if [ "$TINY" = 1 ]; then
  DEVICE="${DEVICE:-cpu}"; BUDGET="${BUDGET:-60}"; WINDOW="${WINDOW:-0.5}"; GRID_WINDOW=1; RUNS=runs/tiny
  BED_STEPS=(--steps 4000)  # the tiny bed rests within a few thousand steps
  export REVS="${REVS:-2}"
else
  DEVICE="${DEVICE:-cuda:0}"; BUDGET="${BUDGET:-540}"; WINDOW="${WINDOW:-25}"; GRID_WINDOW=5; RUNS=runs
  BED_STEPS=()  # the scene's run.steps at most
fi
mkdir -p "$OUT" "$RUNS"
WARPFIB=(python -m warpfib.cli)
CASES=("l4 5" "l4 15" "l4 50" "l4 150" "l6 50")

scene_args() {  # l4|l6 d8|d12 -> the scene file and its --set options
  if [ "$TINY" = 1 ]; then
    echo "scenes/ci_tank.toml --set output.interval=10 --set output.checkpoint=120"
    if [ "$1" = l6 ]; then echo "--set particles.aspect=2.5"; fi
  elif [ "$2" = d12 ]; then echo "scenes/tank_$1.toml"
  else echo "scenes/tank_$1_d8.toml"; fi
}

steps_of() {  # scene args... -> its run.steps, or REVS revolutions of its impeller
  python - "$@" <<'EOF'
import os, sys
from warpfib.scene import Scene
from warpfib.scene.overrides import assign
path, args = sys.argv[1], sys.argv[2:]
text = open(path).read()
for value in args[1::2]:
    text = assign(text, value)
scene = Scene.from_text(text)
revs = os.environ.get("REVS")
print(round(float(revs) * scene.impeller.steps_per_revolution) if revs else scene.steps)
EOF
}

reached() {  # run dir -> the last step its series holds (0 if none)
  python - "$1" <<'EOF'
import sys, h5py
from pathlib import Path
path = Path(sys.argv[1]) / "series.h5"
if not path.is_file():
    print(0)
else:
    with h5py.File(path, "r") as f:
        print(int(f["series/step"][-1]) if len(f["series/step"]) else 0)
EOF
}

behind() {  # NAME=DIR=TARGET ... -> the NAME whose DIR is the smallest fraction of its TARGET short of it
  local item name dir target best="" least=2 at
  for item in "$@"; do
    IFS="=" read -r name dir target <<< "$item"
    at=$(reached "$dir")
    if [ "$at" -lt "$target" ] && python -c "import sys; sys.exit(not $at / $target < $least)"; then
      best=$name; least=$(python -c "print($at / $target)")
    fi
  done
  echo "$best"
}

keep() {  # a run's series as one file under $OUT if below 16 MB (else the figures and JSON carry it)
  local size
  python -c "from warpfib.io.hdf5 import export; export('$1/series.h5', '$RUNS/$2.export.h5')"
  size=$(stat -c %s "$RUNS/$2.export.h5")
  if [ "$size" -lt 16000000 ]; then mv "$RUNS/$2.export.h5" "$OUT/$2.h5"; else echo "not copied: $1's series is $size bytes"; fi
}

leg() {  # run dir, target steps, scene args...: start or continue the run for BUDGET seconds
  local dir=$1 target=$2 status=0 start from
  shift 2
  from=$(reached "$dir")
  start=$(date +%s)
  if [ -f "$dir/checkpoint.h5" ]; then
    timeout -s TERM "$BUDGET" "${WARPFIB[@]}" resume "$dir" --device "$DEVICE" --steps "$target" --quiet || status=$?
  else
    timeout -s TERM "$BUDGET" "${WARPFIB[@]}" run "$@" --out "$dir" --device "$DEVICE" --steps "$target" --quiet --overwrite \
      || status=$?
  fi
  echo "leg of $dir: steps $from -> $(reached "$dir") of $target in $(( $(date +%s) - start )) s (exit $status)"
  if [ "$status" -ne 0 ] && [ "$status" -ne 130 ] && [ "$status" -ne 124 ]; then return "$status"; fi
}

bed() {  # l4|l6 d8|d12: one leg of its bed; `rested` marks one at rest
  local dir="$RUNS/bed_$1_$2" status=0 start
  if [ -f "$dir/rested" ]; then echo "bed $1 $2 at rest"; return 0; fi
  start=$(date +%s)
  # shellcheck disable=SC2046
  timeout -s TERM "$BUDGET" "${WARPFIB[@]}" bed $(scene_args "$1" "$2") "${BED_STEPS[@]}" --out "$dir" --device "$DEVICE" \
    --quiet || status=$?
  echo "bed $1 $2: $(( $(date +%s) - start )) s (exit $status)"
  case "$status" in 0 | 1 | 124 | 130) ;; *) return "$status" ;; esac  # 1: not at rest; 124, 130: stopped
  if [ "$status" -eq 0 ]; then touch "$dir/rested"; echo "bed $1 $2 at rest"; else echo "bed $1 $2 not at rest yet: call again"; fi
  if [ -f "$dir/bed.h5" ]; then cp "$dir/bed.h5" "$OUT/bed_$1_$2.h5"; fi
}

beds() {
  local d
  for d in "l4 d8" "l6 d8"; do
    # shellcheck disable=SC2086
    if [ ! -f "$RUNS/bed_${d/ /_}/rested" ]; then bed $d; return 0; fi
  done
  echo "both beds at d = 8 at rest"
}

case_dir() { echo "$RUNS/tank_$1_${3:-d8}_s$2"; }

case_run() {  # l4|l6 sigma [d8|d12]: one leg of that case, then what it measured
  local d=${3:-d8} dir target
  dir=$(case_dir "$1" "$2" "$d")
  if [ ! -f "$RUNS/bed_$1_$d/bed.h5" ]; then echo "no bed for $1 at $d: run tools/gpu/tank.sh bed $1 $d first"; return 1; fi
  target=$(case_target "$1" "$d")
  if [ "$(reached "$dir")" -ge "$target" ]; then echo "case $1 sigma = $2 $d: done ($target steps)"; else
    # shellcheck disable=SC2046
    leg "$dir" "$target" $(scene_args "$1" "$d") --from-bed "$RUNS/bed_$1_$d" --set "groups.sigma=$2" \
      $([ "$TINY" = 1 ] && echo --set particles.rigid=false)
  fi
  python tools/tank_study.py "$dir" --window "$WINDOW" --out "$dir/plots"
  keep "$dir" "$(basename "$dir")"
}

case_target() {  # l4|l6 [d8|d12] -> the steps a case runs to
  # shellcheck disable=SC2046
  steps_of $(scene_args "$1" "${2:-d8}")
}

case_items() {  # the five cases as NAME=DIR=TARGET, NAME = l4:5 ...
  local c
  for c in "${CASES[@]}"; do
    # shellcheck disable=SC2086
    echo "${c/ /:}=$(case_dir $c)=$(case_target ${c% *})"
  done
}

cases() {  # one leg of the case furthest behind, then the study over all five
  local items next
  mapfile -t items < <(case_items)
  next=$(behind "${items[@]}")
  if [ -n "$next" ]; then case_run "${next%:*}" "${next#*:}"; else echo "all five cases done"; fi
  study
}

study() {
  local runs
  runs=$(for c in "${CASES[@]}"; do d=$(case_dir $c); if [ -f "$d/series.h5" ]; then echo "$d"; fi; done)
  if [ -z "$runs" ]; then echo "no case runs yet"; return 0; fi
  # shellcheck disable=SC2086
  python tools/tank_study.py $runs --window "$WINDOW" --out "$OUT/tank_study" --json "$OUT/tank_study.json"
}

grid_scene() {  # D113|D170|D227 -> scene args (TINY: the tradeoff tank scaled, written to $RUNS)
  if [ "$TINY" = 1 ]; then
    local d path
    case "$1" in D113) d=1 ;; D170) d=1.5 ;; *) d=2 ;; esac
    path="$RUNS/single_$1.toml"
    python - "$d" "$path" <<'EOF'
import sys
sys.path.insert(0, "tools")
from types import SimpleNamespace
from pathlib import Path
from tradeoff import Tank
scene = Tank().scene(float(sys.argv[1]), "standard", {}, SimpleNamespace(max_steps=None, device="cpu"))
Path(sys.argv[2]).write_text(scene.text)
EOF
    local n
    n=$(python -c "from warpfib.scene import Scene; print(round(Scene.load('$path').impeller.steps_per_revolution))")
    echo "$path --set output.interval=$(( (n + 15) / 30 )) --set output.checkpoint=0 --set run.steps=$(( 4 * n ))"
  else
    case "$1" in D113) echo scenes/tank_single_d8.toml ;; D170) echo scenes/tank_single.toml ;; *) echo scenes/tank_single_d16.toml ;; esac
  fi
}

grid_items() {  # the three single-phase runs as NAME=DIR=TARGET
  local g
  for g in D113 D170 D227; do
    # shellcheck disable=SC2046
    echo "$g=$RUNS/tank_single_$g=$(REVS="" steps_of $(grid_scene "$g"))"
  done
}

grid() {  # one leg of the single-phase run furthest behind, then the convergence
  local next g runs="" items
  mapfile -t items < <(grid_items)
  next=$(behind "${items[@]}")
  if [ -n "$next" ]; then
    # shellcheck disable=SC2046
    leg "$RUNS/tank_single_$next" "$(REVS="" steps_of $(grid_scene "$next"))" $(grid_scene "$next")
  else echo "all three single-phase runs done"; fi
  for g in D113 D170 D227; do
    if [ -f "$RUNS/tank_single_$g/series.h5" ]; then runs="$runs $RUNS/tank_single_$g"; keep "$RUNS/tank_single_$g" "tank_single_$g"; fi
  done
  # shellcheck disable=SC2086
  python tools/tank_grid.py $runs --window "$GRID_WINDOW" --json "$OUT/tank_grid.json"
}

unfinished() {  # cases|grid -> the name of a run of it short of its target, or nothing
  local items
  mapfile -t items < <("$1"_items)
  behind "${items[@]}"
}

part="${1:-}"
shift || true
case "$part" in
  beds) beds ;;
  bed) bed "$@" ;;
  grid) grid ;;
  cases) cases ;;
  case) case_run "$@" ;;
  study) study ;;
  energy) python tools/tank_energy.py --device "$DEVICE" --scale 1 2 4 --json "$OUT/tank_energy.json" ;;
  all)  # every part until done (TINY: minutes on the CPU)
    until [ -f "$RUNS/bed_l4_d8/rested" ] && [ -f "$RUNS/bed_l6_d8/rested" ]; do beds; done
    while [ -n "$(unfinished case)" ]; do cases; done
    while [ -n "$(unfinished grid)" ]; do grid; done
    until [ -f "$RUNS/bed_l4_d12/rested" ]; do bed l4 d12; done
    until [ "$(reached "$(case_dir l4 50 d12)")" -ge "$(case_target l4 d12)" ]; do case_run l4 50 d12; done
    ;;
  *) sed -n '2,27p' "$0"; exit 2 ;;
esac
