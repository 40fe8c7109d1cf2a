"""Marker placement: body-frame marker templates to world-frame positions, normals, velocities.

Markers of all bodies are concatenated body-major; the template arrays hold each distinct
template once, and marker m of body b reads its row template_start[b] + m − offsets[b]. Rigid
bodies use `place_markers`; bending cylinders use `place_deformed_markers`, which first moves
each marker with its segment's body-frame rigid motion and adds that motion's velocity, so
rigid scenes pay nothing for bending. Positions are not wrapped into a periodic domain; that is
up to whoever reads them.
"""

import warp as wp


@wp.func
def template_row(m: int, b: int, template_start: wp.array(dtype=wp.int32), offsets: wp.array(dtype=wp.int32)):
    """The row of marker m (of body b) in the template arrays."""
    return template_start[b] + m - offsets[b]


@wp.func
def to_world(
    m: int,
    b: int,
    p: wp.vec3,
    n: wp.vec3,
    v: wp.vec3,
    body_pos: wp.array(dtype=wp.vec3),
    body_quat: wp.array(dtype=wp.quat),
    body_vel: wp.array(dtype=wp.vec3),
    body_omega: wp.array(dtype=wp.vec3),
    out_pos: wp.array(dtype=wp.vec3),
    out_normal: wp.array(dtype=wp.vec3),
    out_vel: wp.array(dtype=wp.vec3),
):
    """Body-frame point p, normal n and velocity v (relative to the body frame) of marker m on
    body b to the world frame: u = V + ω × r + R v."""
    q = body_quat[b]
    r = wp.quat_rotate(q, p)
    out_pos[m] = body_pos[b] + r
    out_normal[m] = wp.quat_rotate(q, n)
    out_vel[m] = body_vel[b] + wp.cross(body_omega[b], r) + wp.quat_rotate(q, v)


@wp.kernel(enable_backward=False)
def place_markers(
    template_pos: wp.array(dtype=wp.vec3),
    template_normal: wp.array(dtype=wp.vec3),
    template_start: wp.array(dtype=wp.int32),
    offsets: wp.array(dtype=wp.int32),
    marker_body: wp.array(dtype=wp.int32),
    selected: int,
    body_selected: wp.array(dtype=wp.int32),
    body_pos: wp.array(dtype=wp.vec3),
    body_quat: wp.array(dtype=wp.quat),
    body_vel: wp.array(dtype=wp.vec3),
    body_omega: wp.array(dtype=wp.vec3),
    out_pos: wp.array(dtype=wp.vec3),
    out_normal: wp.array(dtype=wp.vec3),
    out_vel: wp.array(dtype=wp.vec3),
):
    """One marker per thread: r = q p q̄, x = X + r, n = q n_b q̄, u = V + ω × r (ω world frame).
    selected != 0: only the markers of bodies with body_selected[b] != 0."""
    m = wp.tid()
    b = marker_body[m]
    if selected != 0 and body_selected[b] == 0:
        return
    row = template_row(m, b, template_start, offsets)
    to_world(
        m,
        b,
        template_pos[row],
        template_normal[row],
        wp.vec3(),
        body_pos,
        body_quat,
        body_vel,
        body_omega,
        out_pos,
        out_normal,
        out_vel,
    )


@wp.kernel(enable_backward=False)
def place_deformed_markers(
    template_pos: wp.array(dtype=wp.vec3),
    template_normal: wp.array(dtype=wp.vec3),
    template_start: wp.array(dtype=wp.int32),
    offsets: wp.array(dtype=wp.int32),
    marker_body: wp.array(dtype=wp.int32),
    selected: int,
    body_selected: wp.array(dtype=wp.int32),
    template_segment: wp.array(dtype=wp.int32),
    n_segments: int,
    segment_offset: wp.array(dtype=wp.vec3),
    segment_quat: wp.array(dtype=wp.quat),
    segment_velocity: wp.array(dtype=wp.vec3),
    segment_omega: wp.array(dtype=wp.vec3),
    body_pos: wp.array(dtype=wp.vec3),
    body_quat: wp.array(dtype=wp.quat),
    body_vel: wp.array(dtype=wp.vec3),
    body_omega: wp.array(dtype=wp.vec3),
    out_pos: wp.array(dtype=wp.vec3),
    out_normal: wp.array(dtype=wp.vec3),
    out_vel: wp.array(dtype=wp.vec3),
):
    """As `place_markers`, after the marker's bending segment s (row b · n_segments + its
    template segment) moved it in the body frame: p' = R_s p + t_s, n' = R_s n, with the
    velocity of that motion at p', v_s + ω_s × p' (kernels/fiber.py, `Shape`), added to the
    rigid-body one."""
    m = wp.tid()
    b = marker_body[m]
    if selected != 0 and body_selected[b] == 0:
        return
    row = template_row(m, b, template_start, offsets)
    s = b * n_segments + template_segment[row]
    qs = segment_quat[s]
    p = segment_offset[s] + wp.quat_rotate(qs, template_pos[row])
    v = segment_velocity[s] + wp.cross(segment_omega[s], p)
    to_world(
        m,
        b,
        p,
        wp.quat_rotate(qs, template_normal[row]),
        v,
        body_pos,
        body_quat,
        body_vel,
        body_omega,
        out_pos,
        out_normal,
        out_vel,
    )
