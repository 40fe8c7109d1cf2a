"""Shared test set-up: every device Warp offers here (cpu on CI, cuda:N on the GPU machine)."""

import pytest
import warp as wp

import warpfib  # noqa: F401  (initialises Warp quietly)

DEVICES = [str(d) for d in wp.get_devices()]


def pytest_generate_tests(metafunc):
    if "device" in metafunc.fixturenames:
        metafunc.parametrize("device", DEVICES)


@pytest.fixture
def cuda_device():
    if not wp.get_cuda_device_count():
        pytest.skip("needs a CUDA device")
    return "cuda:0"
