"""Smoke test of tools/bench_mpi.py: two processes on the CPU, the small grid, the lattice step."""

import json
import subprocess
import sys
from pathlib import Path

from mpijobs import TIMEOUT, environment, mpiexec

ROOT = Path(__file__).resolve().parents[1]


def test_scaling_benchmark_measures_one_and_two_processes_in_one_job(tmp_path):
    out = tmp_path / "bench_mpi.json"
    cmd = [
        str(mpiexec()),
        "-n",
        "2",
        sys.executable,
        str(ROOT / "tools" / "bench_mpi.py"),
        "--small",
        "--lattice-only",
        "--steps",
        "2",
        "--device",
        "cpu",
        "--json",
        str(out),
    ]
    subprocess.run(cmd, check=True, capture_output=True, cwd=tmp_path, timeout=TIMEOUT, env=environment())
    records = json.loads(out.read_text())["records"]
    found = {(r["scaling"], r["processes"]): r for r in records}
    assert sorted(found) == [("strong", 1), ("strong", 2), ("weak", 1), ("weak", 2)]
    assert found["strong", 2]["grid"] == found["strong", 1]["grid"] == [40, 40, 36]
    assert found["weak", 2]["grid"] == [40, 40, 72]
    for r in records:
        assert r["mlups"] > 0 and abs(r["mlups_per_process"] * r["processes"] - r["mlups"]) < 1e-9 * r["mlups"]
        assert r["efficiency"] == (1.0 if r["processes"] == 1 else r["mlups"] / (2 * found[r["scaling"], 1]["mlups"]))
