"""Impeller device code: marker placement at a prescribed turn about z, and its torque history.

The impeller turns about the vertical axis through `centre`; the host integrates the angle
exactly (float64, from the speed ramp) and passes its cosine and sine, so nothing accumulates in
float32 on the device. Marker velocities are the rigid rotation u = ω ẑ × r.

The torque history holds, per step of the current output interval, the z torque about the axis
of the fluid (column FLUID, from the immersed boundary's load ranges) and of the contacts
(column SOLIDS, a weighted sum over the contact sub-steps) on the impeller.
"""

import warp as wp

FLUID = wp.constant(0)
SOLIDS = wp.constant(1)


@wp.kernel(enable_backward=False)
def place_impeller(
    template_pos: wp.array(dtype=wp.vec3),
    template_normal: wp.array(dtype=wp.vec3),
    centre: wp.vec3,
    cos_turn: float,
    sin_turn: float,
    omega: float,
    out_pos: wp.array(dtype=wp.vec3),
    out_normal: wp.array(dtype=wp.vec3),
    out_vel: wp.array(dtype=wp.vec3),
):
    """One marker a thread: r = R_z p, x = centre + r, n = R_z n_0, u = ω ẑ × r."""
    m = wp.tid()
    p = template_pos[m]
    n = template_normal[m]
    r = wp.vec3(cos_turn * p[0] - sin_turn * p[1], sin_turn * p[0] + cos_turn * p[1], p[2])
    out_pos[m] = centre + r
    out_normal[m] = wp.vec3(cos_turn * n[0] - sin_turn * n[1], sin_turn * n[0] + cos_turn * n[1], n[2])
    out_vel[m] = wp.vec3(-omega * r[1], omega * r[0], 0.0)


@wp.kernel(enable_backward=False)
def record_fluid_torque(
    segment_torque: wp.array(dtype=wp.vec3),
    first: int,
    count: int,
    history: wp.array2d(dtype=float),
    slot: int,
):
    """Start a step's history row: the z torque summed over the impeller's load ranges, in a fixed order."""
    total = wp.float64(0.0)
    for k in range(count):
        total += wp.float64(segment_torque[first + k][2])
    history[slot, FLUID] = float(total)
    history[slot, SOLIDS] = 0.0


@wp.kernel(enable_backward=False)
def add_solids_torque(total_torque: wp.array(dtype=wp.vec3), weight: float, history: wp.array2d(dtype=float), slot: int):
    """Add one contact sub-step's z torque on the impeller, weighted by its share of the step."""
    history[slot, SOLIDS] = history[slot, SOLIDS] + weight * total_torque[0][2]
