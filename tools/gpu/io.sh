#!/usr/bin/env bash
# Run directories on one CUDA GPU, from the repository root; every result file goes to $OUT.
#   quiet     `warpfib run --quiet` on cuda:0 prints only its result lines (no Warp banner)
#   stops     Ctrl-C and kill -9 on a cuda:0 run, then `warpfib resume`: bit-identical to the
#             uninterrupted run (checkpoint arrays and series; no stage without usd-core)
#   speed     a whole settling_rigid run of 5000 steps, outputs and checkpoint included
#   pytest    the cuda:0 cases of tests/test_outputs.py
# Expected on an H100: about 5 minutes, most of it compiling the kernels on a fresh machine.
set -euo pipefail
: "${OUT:?set OUT to the folder for the result files}"
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1

echo "== quiet"
python -m warpfib.cli run scenes/ci_settling.toml --device cuda:0 --quiet --out "$OUT/quiet" > "$OUT/quiet.txt" 2>&1
cat "$OUT/quiet.txt"
python - "$OUT/quiet.txt" <<'PY'
import re, sys
allowed = (r"step \d+: settling Reynolds number, measured \S+", r"speed: .* MLUPS on cuda:0 \(after the first step\)", r"wrote \S+",
           r"warning: no playback\.usd: writing USD stages needs usd-core.*")
other = [line for line in open(sys.argv[1]).read().splitlines() if not any(re.fullmatch(p, line) for p in allowed)]
print("quiet: only result lines" if not other else f"quiet: {len(other)} other lines: {other}")
PY

echo "== stops"
python - "$OUT" <<'PY' 2>&1 | tee "$OUT/stops.txt"
import signal, sys, time
from pathlib import Path

sys.path.insert(0, "tests")
from rundirs import assert_same_run, rows, wait_for, warpfib

from warpfib.run import run
from warpfib.scene import Scene

out = Path(sys.argv[1])
text = (Path("scenes/ci_settling.toml").read_text()
        .replace("interval = 100", "interval = 50\ncheckpoint = 100").replace("steps = 300", "steps = 1500"))
scene_file = out / "gpu_settling.toml"
scene_file.write_text(text)
start = time.perf_counter()
run(Scene.from_text(text, name="gpu_settling"), "cuda:0", out / "reference", progress=False)
print(f"reference: 1500 steps on cuda:0 in {time.perf_counter() - start:.1f} s")
for sig in (signal.SIGINT, signal.SIGKILL):
    folder = out / sig.name
    proc = warpfib("run", scene_file, "--out", folder, "--device", "cuda:0", "--quiet")
    wait_for(lambda: rows(folder) >= 8, timeout=600, what="8 rows")
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=600)
    print(f"{sig.name}: exit {proc.returncode} {stderr.strip()}")
    resumed = warpfib("resume", folder, "--quiet")
    stdout, stderr = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, stderr
    assert_same_run(folder, out / "reference")
    print(f"{sig.name}: resumed to step 1500, bit-identical to the uninterrupted run")
PY

echo "== speed"
start=$SECONDS
python -m warpfib.cli run scenes/settling_rigid.toml --device cuda:0 --steps 5000 --quiet --out "$OUT/settling_rigid" \
    2>&1 | tee "$OUT/speed.txt"
echo "wall $((SECONDS - start)) s (process start and kernel compilation included)" | tee -a "$OUT/speed.txt"

echo "== pytest"
python -m pytest -q -s -k cuda -p no:cacheprovider tests/test_outputs.py 2>&1 | tee "$OUT/pytest.txt"
