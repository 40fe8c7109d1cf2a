"""Shared test set-up: every device Warp offers here (cpu on CI, cuda:N on the GPU machine)."""

import pytest
import warp as wp

import warpfib  # noqa: F401  (initialises Warp quietly)

DEVICES = [str(d) for d in wp.get_devices()]


def pytest_generate_tests(metafunc):
    if "device" in metafunc.fixturenames:
        metafunc.parametrize("device", DEVICES)


def pytest_collection_modifyitems(items):
    """Tests that take `cuda_device` answer to `-k cuda` as the cuda:0 cases of the others do
    (tools/gpu_runs.sh tests selects them so)."""
    for item in items:
        if "cuda_device" in item.fixturenames:
            item.extra_keyword_matches.add("cuda")


@pytest.fixture
def cuda_device():
    if not wp.get_cuda_device_count():
        pytest.skip("needs a CUDA device")
    return "cuda:0"
