"""Impeller device code: marker and bounding-capsule placement at a prescribed turn about z, and
its torque history.

The impeller turns about the vertical axis through `centre`. Its angle is integrated exactly
from the speed ramp, in float64, from the device's step count (kernels/clock.py): `turned` and
`angular_speed` repeat warpfib.impeller's host functions operation for operation, so the device
gets the host's float64 angle and speed bit for bit; only the angle's cosine and sine (float64,
then rounded to float32) may differ from the host's by the device's libm. Nothing accumulates in
float32. Marker velocities are the rigid rotation u = ω ẑ × r.

The torque history holds, per step of the current output interval, the z torque about the axis
of the fluid (column FLUID, from the immersed boundary's load ranges) and of the contacts
(column SOLIDS, a weighted sum over the contact sub-steps) on the impeller. Its cursor, on the
device, holds the row of the step under way (SLOT) and the steps recorded since the host last
read the history (RECORDED).
"""

import math

import warp as wp

from warpfib.kernels.contact_points import Capsule
from warpfib.kernels.markers import Placed

FLUID = wp.constant(0)
SOLIDS = wp.constant(1)
SLOT = wp.constant(0)
RECORDED = wp.constant(1)
TURN = wp.constant(wp.float64(2.0 * math.pi))  # a float literal in a kernel would be float32


@wp.struct
class Drive:
    """The prescribed turn: the axis through centre, the device's step count clock[0], the
    rate 2πN and the ramp's steps."""

    centre: wp.vec3
    clock: wp.array(dtype=int)
    rate: wp.float64
    ramp: int


@wp.func
def turned(rate: wp.float64, ramp: int, step: int):
    """Angle after `step` steps (radians, not wrapped), rate = 2πN: warpfib.impeller.turned."""
    t = wp.float64(step)
    if step >= ramp:
        return rate * (t - wp.float64(0.5) * wp.float64(ramp))
    return rate * t * t / (wp.float64(2.0) * wp.float64(ramp))


@wp.func
def angular_speed(rate: wp.float64, ramp: int, step: int):
    """ω = 2πN min(t / t_r, 1), radians per step: warpfib.impeller.angular_speed."""
    if step >= ramp:
        return rate * wp.float64(1.0)
    return rate * (wp.float64(step) / wp.float64(ramp))


@wp.func
def turn(rate: wp.float64, ramp: int, step: int):
    """(cos θ, sin θ, ω) in float32 at `step`, θ wrapped to [0, 2π) in float64 first."""
    angle = wp.mod(turned(rate, ramp, step), TURN)
    return wp.vec3(float(wp.cos(angle)), float(wp.sin(angle)), float(angular_speed(rate, ramp, step)))


@wp.func
def turn_now(d: Drive):
    """`turn` at the clock's step."""
    return turn(d.rate, d.ramp, d.clock[0])


@wp.func
def about_z(t: wp.vec3, p: wp.vec3):
    """p turned about z by the angle whose (cos, sin) are t[0], t[1]."""
    return wp.vec3(t[0] * p[0] - t[1] * p[1], t[1] * p[0] + t[0] * p[1], p[2])


@wp.kernel(enable_backward=False)
def place_impeller(
    template_position: wp.array(dtype=wp.vec3), template_normal: wp.array(dtype=wp.vec3), drive: Drive, out: Placed
):
    """One marker a thread: r = R_z p, x = centre + r, n = R_z n_0, u = ω ẑ × r at the clock's step."""
    m = wp.tid()
    t = turn_now(drive)
    r = about_z(t, template_position[m])
    out.position[m] = drive.centre + r
    out.normal[m] = about_z(t, template_normal[m])
    out.velocity[m] = wp.vec3(-t[2] * r[1], t[2] * r[0], 0.0)


@wp.kernel(enable_backward=False)
def place_capsules(template_capsules: wp.array(dtype=Capsule), drive: Drive, out: wp.array(dtype=Capsule)):
    """One bounding capsule a thread, turned as the markers at the clock's step."""
    k = wp.tid()
    t = turn_now(drive)
    c = template_capsules[k]
    placed = Capsule()
    placed.a = drive.centre + about_z(t, c.a)
    placed.b = drive.centre + about_z(t, c.b)
    placed.radius = c.radius
    out[k] = placed


@wp.kernel(enable_backward=False)
def record_fluid_torque(
    segment_torque: wp.array(dtype=wp.vec3),
    first: int,
    count: int,
    history: wp.array2d(dtype=float),
    cursor: wp.array(dtype=int),
):
    """Start a step's history row, the next after those recorded since the last read (wrapping
    around): the z torque summed over the impeller's load ranges, in a fixed order."""
    slot = cursor[RECORDED] % history.shape[0]
    cursor[SLOT] = slot
    cursor[RECORDED] = cursor[RECORDED] + 1
    total = wp.float64(0.0)
    for k in range(count):
        total += wp.float64(segment_torque[first + k][2])
    history[slot, FLUID] = float(total)
    history[slot, SOLIDS] = 0.0


@wp.kernel(enable_backward=False)
def add_solids_torque(
    total_torque: wp.array(dtype=wp.vec3), weight: float, history: wp.array2d(dtype=float), cursor: wp.array(dtype=int)
):
    """Add one contact sub-step's z torque on the impeller, weighted by its share of the step."""
    slot = cursor[SLOT]
    history[slot, SOLIDS] = history[slot, SOLIDS] + weight * total_torque[0][2]
