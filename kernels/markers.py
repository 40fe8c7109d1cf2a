"""Marker placement: body-frame marker templates to world-frame positions, normals, velocities.

Markers of all bodies are concatenated body-major; the template arrays hold each distinct
template once, and marker m of body b reads its row start[b] + m − offsets[b] (`Templates`).
Rigid bodies use `place_markers`; bending cylinders use `place_deformed_markers`, which first
moves each marker with its segment's body-frame rigid motion and adds that motion's velocity,
so rigid scenes pay nothing for bending. Both end in one body-to-world transform, `to_world`.
Positions are not wrapped into a periodic domain; that is up to whoever reads them.

After a break, `follow_rows` hands the items of the cut bodies' segment rows (the markers, the
immersed boundary's load ranges) to the body that holds each row now.
"""

import warp as wp

from warpfib.kernels.bodies import Cuts, Pose, Segments
from warpfib.kernels.fiber import Shape


@wp.struct
class Templates:
    """The markers' templates: per distinct template row its body-frame position, normal and
    bending segment; per body start (its template's first row), offsets (its first marker) and
    first_segment (the row of its first segment in per-segment arrays, warpfib/markers.py
    `MarkerSet`); per marker home, the body it was built on (its template and segment rows), and
    body, the body that holds it now (whose pose places it; a break changes it)."""

    position: wp.array(dtype=wp.vec3)
    normal: wp.array(dtype=wp.vec3)
    segment: wp.array(dtype=wp.int32)
    start: wp.array(dtype=wp.int32)
    offsets: wp.array(dtype=wp.int32)
    first_segment: wp.array(dtype=wp.int32)
    home: wp.array(dtype=wp.int32)
    body: wp.array(dtype=wp.int32)


@wp.struct
class Placed:
    """Placed markers, world frame, one row a marker: position, outward normal, velocity."""

    position: wp.array(dtype=wp.vec3)
    normal: wp.array(dtype=wp.vec3)
    velocity: wp.array(dtype=wp.vec3)


@wp.func
def template_row(t: Templates, m: int, b: int):
    """The row of marker m (of body b) in the template arrays."""
    return t.start[b] + m - t.offsets[b]


@wp.func
def to_world(m: int, b: int, p: wp.vec3, n: wp.vec3, v: wp.vec3, pose: Pose, out: Placed):
    """Body-frame point p, normal n and velocity v (relative to the body frame) of marker m on
    body b to the world frame: u = V + ω × r + R v."""
    q = pose.quat[b]
    r = wp.quat_rotate(q, p)
    out.position[m] = pose.position[b] + r
    out.normal[m] = wp.quat_rotate(q, n)
    out.velocity[m] = pose.velocity[b] + wp.cross(pose.omega[b], r) + wp.quat_rotate(q, v)


@wp.kernel(enable_backward=False)
def place_markers(
    templates: Templates, selected: int, body_selected: wp.array(dtype=wp.int32), pose: Pose, out: Placed
):
    """One marker per thread: r = q p q̄, x = X + r, n = q n_b q̄, u = V + ω × r (ω world frame).
    selected != 0: only the markers of bodies with body_selected[b] != 0."""
    m = wp.tid()
    b = templates.body[m]
    if selected != 0 and body_selected[b] == 0:
        return
    row = template_row(templates, m, templates.home[m])
    to_world(m, b, templates.position[row], templates.normal[row], wp.vec3(), pose, out)


@wp.kernel(enable_backward=False)
def place_deformed_markers(
    templates: Templates,
    selected: int,
    body_selected: wp.array(dtype=wp.int32),
    shape: Shape,
    pose: Pose,
    out: Placed,
):
    """As `place_markers`, after the marker's bending segment s (row first_segment[home] + its
    template segment) moved it in the body frame: p' = R_s p + t_s, n' = R_s n, with the
    velocity of that motion at p', v_s + ω_s × p' (kernels/fiber.py, `Shape`), added to the
    rigid-body one."""
    m = wp.tid()
    b = templates.body[m]
    if selected != 0 and body_selected[b] == 0:
        return
    home = templates.home[m]
    row = template_row(templates, m, home)
    s = templates.first_segment[home] + templates.segment[row]
    qs = shape.quat[s]
    p = shape.offset[s] + wp.quat_rotate(qs, templates.position[row])
    v = shape.velocity[s] + wp.cross(shape.omega[s], p)
    to_world(m, b, p, wp.quat_rotate(qs, templates.normal[row]), v, pose, out)


@wp.func
def hand_over_rows(segments: Segments, b: int, row_start: wp.array(dtype=wp.int32), body: wp.array(dtype=wp.int32)):
    """Items row_start[r] ... row_start[r + 1] - 1 of each segment row r of body b to segments.body[r]."""
    first = segments.first[b]
    for r in range(first, first + segments.count[b]):
        holder = segments.body[r]
        for m in range(row_start[r], row_start[r + 1]):
            body[m] = holder


@wp.kernel(enable_backward=False)
def follow_rows(cuts: Cuts, segments: Segments, row_start: wp.array(dtype=wp.int32), body: wp.array(dtype=wp.int32)):
    """One thread a body slot: after a break of slot b, the items of the rows of b and of
    cuts.child[b] take their row's body (Segments); with cuts.every != 0, those of every slot
    (an empty slot has no rows). Slots no break touched return at once."""
    b = wp.tid()
    child = cuts.child[b]
    if cuts.every != 0:
        child = -1
    elif child < 0:
        return
    hand_over_rows(segments, b, row_start, body)
    if child >= 0:
        hand_over_rows(segments, child, row_start, body)
