"""Loads on the bodies from the fluid, gravity and contacts: one thread a body, in float64.

Segment sums come from the immersed boundary (kernels/ibm.py) and the contacts, ordered by body
(n_segments per body); each body sums its own in a fixed order, so the result does not depend
on scheduling.
"""

import warp as wp

from warpfib.kernels import fixed_point

NO_STEP = wp.constant(2147483647)  # bad_step until some load goes non-finite


@wp.func
def segment_sum(values: wp.array(dtype=wp.vec3), b: int, n_segments: int):
    total = wp.vec3d()
    for s in range(n_segments):
        total += wp.vec3d(values[b * n_segments + s])
    return total


@wp.func
def fixed_vec3d(sums: wp.array2d(dtype=wp.int64), b: int):
    """A fixed-point sum with its NONFINITE count (kernels/fixed_point.py), NaN if that is not 0."""
    if sums[b, fixed_point.NONFINITE] != wp.int64(0):
        return wp.vec3d(wp.float64(wp.nan))
    return wp.vec3d(wp.float64(sums[b, 0]), wp.float64(sums[b, 1]), wp.float64(sums[b, 2])) * fixed_point.UNIT


@wp.kernel(enable_backward=False)
def filtered_loads(
    segment_force: wp.array(dtype=wp.vec3),
    segment_torque: wp.array(dtype=wp.vec3),
    n_segments: int,
    inside: int,
    inside_linear: wp.array2d(dtype=wp.int64),
    inside_angular: wp.array2d(dtype=wp.int64),
    previous: int,
    previous_linear: wp.array(dtype=wp.vec3d),
    previous_angular: wp.array(dtype=wp.vec3d),
    gravity: wp.array(dtype=wp.vec3d),
    beta: wp.float64,
    clock: wp.array(dtype=int),
    load_force: wp.array(dtype=wp.vec3d),
    load_torque: wp.array(dtype=wp.vec3d),
    bad_step: wp.array(dtype=int),
):
    """The low-pass filtered load of the virtual-mass update (warpfib/simulation.py, VIRTUAL_MASS):

        F = sum_s F_s + (I_b - I_b,prev)     T = sum_s T_s + (J_b - J_b,prev)
        F_eff = (F + G + beta F_eff,prev) / (1 + beta)      T_eff = (T + beta T_eff,prev) / (1 + beta)

    with I_b, J_b the fluid momentum inside the body (inside != 0, fixed point, kernels/ibm.py;
    the difference only once a previous value exists) and G gravity minus buoyancy. A non-finite F or T records the
    first step it happened in (the clock's, kernels/clock.py) in bad_step[0]."""
    b = wp.tid()
    f = segment_sum(segment_force, b, n_segments)
    t = segment_sum(segment_torque, b, n_segments)
    if inside != 0:
        li = fixed_vec3d(inside_linear, b)
        la = fixed_vec3d(inside_angular, b)
        if previous != 0:
            f += li - previous_linear[b]
            t += la - previous_angular[b]
        previous_linear[b] = li
        previous_angular[b] = la
    if not (wp.isfinite(f) and wp.isfinite(t)):
        wp.atomic_min(bad_step, 0, clock[0])
    one = wp.float64(1.0)
    load_force[b] = (f + gravity[b] + beta * load_force[b]) / (one + beta)
    load_torque[b] = (t + beta * load_torque[b]) / (one + beta)


@wp.kernel(enable_backward=False)
def add_segment_loads(
    force: wp.array(dtype=wp.vec3d),
    torque: wp.array(dtype=wp.vec3d),
    segment_force: wp.array(dtype=wp.vec3),
    segment_torque: wp.array(dtype=wp.vec3),
    n_segments: int,
    total_force: wp.array(dtype=wp.vec3d),
    total_torque: wp.array(dtype=wp.vec3d),
):
    """total = force + the body's segment sums (the contacts' loads of a sub-step)."""
    b = wp.tid()
    total_force[b] = force[b] + segment_sum(segment_force, b, n_segments)
    total_torque[b] = torque[b] + segment_sum(segment_torque, b, n_segments)
