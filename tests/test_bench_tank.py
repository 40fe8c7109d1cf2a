"""Smoke test of tools/bench_tank.py on a tiny tank (the GPU run uses the full one)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("impeller", [False, True], ids=["suspension", "stirred"])
def test_tank_benchmark_runs_small_and_reports_every_stage(tmp_path, impeller):
    """Eager and replayed; with the impeller, the cylinders it would cut are left out (some remain)."""
    out = tmp_path / "bench_tank.json"
    cmd = [
        sys.executable,
        str(ROOT / "tools" / "bench_tank.py"),
        "--small",
        "--steps",
        "1",
        "--storage",
        "fp32",
        "--device",
        "cpu",
        "--json",
        str(out),
    ] + ["--impeller"] * impeller
    subprocess.run(cmd, check=True, capture_output=True, cwd=tmp_path)
    record = json.loads(out.read_text())
    run = record["runs"][0]
    assert record["impeller"] == impeller and run["storage"] == "fp32"
    assert 0 < run["cylinders"] < 12 if impeller else run["cylinders"] == 12
    stages = (
        "lattice_step",
        "lattice_step_replayed",
        "markers",
        "immersed_boundary",
        "internal_momentum",
        "contacts",
        "bodies_and_bending",
        "whole_step",
        "whole_step_replayed",
    )
    assert all(run["ms"][s] > 0.0 for s in stages)
    assert np.isclose(run["step_over_lattice"], run["ms"]["whole_step"] / run["ms"]["lattice_step"])
    assert 0 < run["stencil_nodes"] <= run["node_capacity"]
    assert run["eager"]["launches_per_step"]["kernels"] >= 10 and run["eager"]["launches_per_step"]["graphs"] == 0
    assert run["replayed"]["launches_per_step"] == {"kernels": 0, "graphs": 0.5}  # one graph a pair of steps
    assert run["eager"]["host_ms_per_step"] > 0.0 and run["replayed"]["host_ms_per_step"] > 0.0
    # populations alone are 152 B a cell in fp32
    assert 152.0 < run["bytes_per_cell"] and 0.0 < run["ib_bytes_per_cell"] < run["bytes_per_cell"] - 152.0
