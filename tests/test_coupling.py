"""The coupling's per-body sums of segment loads, over bodies of different segment ranges."""

import numpy as np
import pytest
import warp as wp

from warpfib.bodies import segment_ranges
from warpfib.coupling import body_loads, segment_loads
from warpfib.kernels import coupling as kernels
from warpfib.kernels import fixed_point

COUNTS = (3, 5)  # segments of the two bodies
ROWS = 10  # two rows past the bodies' (an impeller's load ranges), which no body reads


def vec3d(values, device):
    return wp.array(np.asarray(values, np.float64), dtype=wp.vec3d, device=device)


def loads_on_segments(rng, device):
    """Random float32 segment forces and torques; the rows past the bodies' are NaN."""
    values = rng.normal(size=(2, ROWS, 3)).astype(np.float32)
    values[:, sum(COUNTS) :] = np.nan
    arrays = (wp.array(v, dtype=wp.vec3, device=device) for v in values)
    return values.astype(np.float64), segment_loads(*arrays)


def body_sums(values) -> np.ndarray:
    """(force or torque, body, 3): each body's segment rows summed, the reference."""
    first = np.cumsum(COUNTS) - COUNTS
    return np.stack([values[:, a : a + n].sum(axis=1) for a, n in zip(first, COUNTS)], axis=1)


def test_filtered_loads_sum_each_body_over_its_range(device):
    """F_eff = (sum over the range + G + beta F_prev) / (1 + beta), the same for the torque
    without G, against numpy; the NaN rows past the ranges would make any wrong range NaN."""
    rng = np.random.default_rng(7)
    values, fluid = loads_on_segments(rng, device)
    gravity, previous = rng.normal(size=(2, 2, 3))
    inside = kernels.Inside()
    inside.measured, inside.known = 0, 0
    inside.sum_linear = inside.sum_angular = wp.zeros((2, fixed_point.COUNTED), dtype=wp.int64, device=device)
    inside.linear, inside.angular = (wp.zeros(2, dtype=wp.vec3d, device=device) for _ in range(2))
    inside.fresh = wp.zeros(2, dtype=int, device=device)
    load = body_loads(vec3d(previous, device), vec3d(-previous, device))
    bad_step = wp.full(1, kernels.NO_STEP, dtype=int, device=device)
    clock = wp.zeros(1, dtype=int, device=device)
    beta = 0.8
    wp.launch(
        kernels.filtered_loads,
        2,
        [segment_ranges(COUNTS, device), fluid, inside, vec3d(gravity, device), beta, clock, load, bad_step],
        device=device,
    )
    force, torque = body_sums(values)
    np.testing.assert_allclose(load.force.numpy(), (force + gravity + beta * previous) / (1 + beta), rtol=1e-12)
    np.testing.assert_allclose(load.torque.numpy(), (torque - beta * previous) / (1 + beta), rtol=1e-12)
    assert bad_step.numpy()[0] == kernels.NO_STEP


def test_contact_sub_step_adds_each_body_range(device):
    """total = load + the sums of the contacts' segment loads over each body's range."""
    rng = np.random.default_rng(11)
    values, touching = loads_on_segments(rng, device)
    drive = rng.normal(size=(2, 2, 3))
    load = body_loads(*(vec3d(v, device) for v in drive))
    total = body_loads(*(wp.zeros(2, dtype=wp.vec3d, device=device) for _ in range(2)))
    wp.launch(kernels.add_segment_loads, 2, [segment_ranges(COUNTS, device), load, touching, total], device=device)
    sums = body_sums(values)
    np.testing.assert_allclose(total.force.numpy(), drive[0] + sums[0], rtol=1e-12)
    np.testing.assert_allclose(total.torque.numpy(), drive[1] + sums[1], rtol=1e-12)


@pytest.mark.parametrize("counts", [[3, 0], [[3, 5]], [2, -1]])
def test_segment_ranges_need_a_segment_a_body(counts):
    with pytest.raises(ValueError, match="segment counts"):
        segment_ranges(counts)
