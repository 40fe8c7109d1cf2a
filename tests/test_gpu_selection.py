"""`tools/gpu_runs.sh tests` picks the GPU cases with `pytest -k cuda`: the cuda:0 case of each
device-parametrised test and, through tests/conftest.py, each test that takes `cuda_device`,
whatever its name."""

import subprocess
import sys

from readme import ROOT


def test_minus_k_cuda_selects_the_tests_that_take_cuda_device():
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", "-k", "cuda"]
        + ["tests/test_torque.py", "tests/test_graph.py"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    selected = {line.split("::")[1] for line in done.stdout.splitlines() if "::" in line}
    # the first name does not say cuda: only its fixture does
    assert "test_power_check_errors_converge_at_their_orders" in selected, done.stdout + done.stderr
    assert "test_cuda_graph_replay_equals_eager_and_allocates_nothing" in selected
    assert "test_tank_drive_torque_leaves_through_the_walls[cpu]" not in selected  # the CPU cases stay out
