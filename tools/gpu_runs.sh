#!/usr/bin/env bash
# The GPU runs of the project, one or more phases per call, from the repository root on a CUDA
# machine (warp, numpy, h5py, tqdm, matplotlib, pytest there; usd-core need not be).
#
#   tools/gpu_runs.sh tests              the cuda:0 cases of every device-parametrised test
#   tools/gpu_runs.sh perf contacts      tools/gpu/perf.sh, tools/gpu/contacts.sh, ...
#   tools/gpu_runs.sh "tank bed l4 d8"   a phase with arguments (quoted): tools/gpu/tank.sh bed l4 d8
#
# Each phase writes its files under a folder of its own and comes back as one archive,
# "$OUT/<phase>.tgz" (the device machine returns at most 8 files), with its log inside and its
# wall time printed; a failing phase is reported and the next one still runs. A phase that runs
# past PHASE_TIMEOUT seconds (default 560, under the device machine's 600 s a command) is
# stopped and its files up to then still come back.
set -uo pipefail
: "${OUT:?set OUT to the folder for the result files}"
export PYTHONUNBUFFERED=1
WORK="${WORK:-/tmp/gpu_runs}"
mkdir -p "$OUT" "$WORK"
# kernels/ is warpfib.kernels once installed; where the editable install failed, link it in place
python -c "import warpfib.kernels" 2>/dev/null || ln -sfn ../kernels warpfib/kernels
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader | tee "$OUT/card.txt"

status=0
for phase in "$@"; do
  read -r -a words <<<"$phase"
  name=$(IFS=_; echo "${words[*]}")
  dir="$WORK/$name"
  mkdir -p "$dir"
  start=$(date +%s)
  if [ "${words[0]}" = tests ]; then
    timeout "${PHASE_TIMEOUT:-560}" python -m pytest -q -k cuda -n 8 -p no:cacheprovider --durations=15 tests \
      "${words[@]:1}" >"$dir/log.txt" 2>&1
  else
    OUT="$dir" timeout "${PHASE_TIMEOUT:-560}" bash "tools/gpu/${words[0]}.sh" "${words[@]:1}" >"$dir/log.txt" 2>&1
  fi
  code=$?
  [ $code -eq 0 ] || status=1
  echo "== $phase: exit $code after $(( $(date +%s) - start )) s"
  tail -n 25 "$dir/log.txt"
  tar czf "$OUT/$name.tgz" -C "$WORK" "$name"
done
exit $status
