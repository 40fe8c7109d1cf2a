"""Loads on the bodies from the fluid, gravity and contacts: one thread a body, in float64.

Segment sums come from the immersed boundary (kernels/ibm.py) and the contacts, one row a
segment; each body sums those of its range (kernels/bodies.py `Segments`) in a fixed order, so
the result does not depend on scheduling.
"""

import warp as wp

from warpfib.kernels import fixed_point
from warpfib.kernels.bodies import Cuts, Segments

NO_STEP = wp.constant(2147483647)  # bad_step until some load goes non-finite


@wp.func
def segment_sum(values: wp.array(dtype=wp.vec3), ranges: Segments, b: int):
    """The sum of body b's segment rows, in segment order."""
    total = wp.vec3d()
    first = ranges.first[b]
    for s in range(first, first + ranges.count[b]):
        total += wp.vec3d(values[s])
    return total


@wp.func
def fixed_vec3d(sums: wp.array2d(dtype=wp.int64), b: int):
    """A fixed-point sum with its NONFINITE count (kernels/fixed_point.py), NaN if that is not 0."""
    if sums[b, fixed_point.NONFINITE] != wp.int64(0):
        return wp.vec3d(wp.float64(wp.nan))
    return wp.vec3d(wp.float64(sums[b, 0]), wp.float64(sums[b, 1]), wp.float64(sums[b, 2])) * fixed_point.UNIT


@wp.struct
class SegmentLoads:
    """Loads on the segments of the bodies (world frame; the immersed boundary's or the
    contacts'), one row a segment (rows past the bodies' ranges are not read)."""

    force: wp.array(dtype=wp.vec3)
    torque: wp.array(dtype=wp.vec3)


@wp.struct
class BodyLoads:
    """Per body a force and a torque (world frame, float64)."""

    force: wp.array(dtype=wp.vec3d)
    torque: wp.array(dtype=wp.vec3d)


@wp.struct
class Inside:
    """The fluid momentum inside each body: this step's (measured != 0; fixed point with its
    NONFINITE count, kernels/ibm.py) and the last step's (known != 0: `linear`, `angular` hold it,
    except for a body whose fresh != 0: one a break changed, whose difference starts anew)."""

    measured: int
    sum_linear: wp.array2d(dtype=wp.int64)
    sum_angular: wp.array2d(dtype=wp.int64)
    known: int
    linear: wp.array(dtype=wp.vec3d)
    angular: wp.array(dtype=wp.vec3d)
    fresh: wp.array(dtype=int)


@wp.kernel(enable_backward=False)
def filtered_loads(
    ranges: Segments,
    fluid: SegmentLoads,
    inside: Inside,
    gravity: wp.array(dtype=wp.vec3d),
    beta: wp.float64,
    clock: wp.array(dtype=int),
    load: BodyLoads,
    bad_step: wp.array(dtype=int),
):
    """The low-pass filtered load of the virtual-mass update (warpfib/coupling.py, VIRTUAL_MASS):

        F = sum_s F_s + (I_b - I_b,prev)     T = sum_s T_s + (J_b - J_b,prev)
        F_eff = (F + G + beta F_eff,prev) / (1 + beta)      T_eff = (T + beta T_eff,prev) / (1 + beta)

    with F_s, T_s the fluid's loads on the segments of the body's range, I_b, J_b the fluid momentum inside the body (the
    difference only once a previous value is known) and G gravity minus buoyancy. A non-finite
    F or T records the first step it happened in (the clock's, kernels/clock.py) in bad_step[0]."""
    b = wp.tid()
    f = segment_sum(fluid.force, ranges, b)
    t = segment_sum(fluid.torque, ranges, b)
    if inside.measured != 0:
        li = fixed_vec3d(inside.sum_linear, b)
        la = fixed_vec3d(inside.sum_angular, b)
        if inside.fresh[b] != 0:
            inside.fresh[b] = 0
        elif inside.known != 0:
            f += li - inside.linear[b]
            t += la - inside.angular[b]
        inside.linear[b] = li
        inside.angular[b] = la
    if not (wp.isfinite(f) and wp.isfinite(t)):
        wp.atomic_min(bad_step, 0, clock[0])
    one = wp.float64(1.0)
    load.force[b] = (f + gravity[b] + beta * load.force[b]) / (one + beta)
    load.torque[b] = (t + beta * load.torque[b]) / (one + beta)


@wp.kernel(enable_backward=False)
def add_segment_loads(ranges: Segments, load: BodyLoads, segments: SegmentLoads, total: BodyLoads):
    """total = load + the sums over the body's segments (the contacts' loads of a sub-step)."""
    b = wp.tid()
    total.force[b] = load.force[b] + segment_sum(segments.force, ranges, b)
    total.torque[b] = load.torque[b] + segment_sum(segments.torque, ranges, b)


@wp.kernel(enable_backward=False)
def share_loads(cuts: Cuts, ranges: Segments, load: BodyLoads, fresh: wp.array(dtype=int)):
    """A body cut in two (cuts.child[b] = k): both fragments take the filtered load in proportion
    to their segments, and their inside momentum's difference starts anew."""
    b = wp.tid()
    k = cuts.child[b]
    if k < 0:
        return
    total = wp.float64(ranges.count[b] + ranges.count[k])
    kept = wp.float64(ranges.count[b]) / total
    given = wp.float64(ranges.count[k]) / total
    force = load.force[b]
    torque = load.torque[b]
    load.force[b] = kept * force
    load.torque[b] = kept * torque
    load.force[k] = given * force
    load.torque[k] = given * torque
    fresh[b] = 1
    fresh[k] = 1
