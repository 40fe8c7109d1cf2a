"""Marker placement: body-frame marker templates to world-frame positions, normals, velocities.

Markers of all bodies are concatenated body-major; the template arrays are per marker (the
host replicates each body's template). Rigid bodies use `place_markers`; bending cylinders use
`place_deformed_markers`, which first moves each marker with its segment's body-frame rigid
motion, so rigid scenes pay nothing for bending. Positions are not wrapped into a periodic
domain; that is up to whoever reads them.
"""

import warp as wp


@wp.kernel(enable_backward=False)
def place_markers(
    template_pos: wp.array(dtype=wp.vec3),
    template_normal: wp.array(dtype=wp.vec3),
    marker_body: wp.array(dtype=wp.int32),
    body_pos: wp.array(dtype=wp.vec3),
    body_quat: wp.array(dtype=wp.quat),
    body_vel: wp.array(dtype=wp.vec3),
    body_omega: wp.array(dtype=wp.vec3),
    out_pos: wp.array(dtype=wp.vec3),
    out_normal: wp.array(dtype=wp.vec3),
    out_vel: wp.array(dtype=wp.vec3),
):
    """One marker per thread: r = q p q̄, x = X + r, n = q n_b q̄, u = V + ω × r (ω world frame)."""
    m = wp.tid()
    b = marker_body[m]
    q = body_quat[b]
    r = wp.quat_rotate(q, template_pos[m])
    out_pos[m] = body_pos[b] + r
    out_normal[m] = wp.quat_rotate(q, template_normal[m])
    out_vel[m] = body_vel[b] + wp.cross(body_omega[b], r)


@wp.kernel(enable_backward=False)
def place_deformed_markers(
    template_pos: wp.array(dtype=wp.vec3),
    template_normal: wp.array(dtype=wp.vec3),
    marker_body: wp.array(dtype=wp.int32),
    marker_segment: wp.array(dtype=wp.int32),
    segment_offset: wp.array(dtype=wp.vec3),
    segment_quat: wp.array(dtype=wp.quat),
    body_pos: wp.array(dtype=wp.vec3),
    body_quat: wp.array(dtype=wp.quat),
    body_vel: wp.array(dtype=wp.vec3),
    body_omega: wp.array(dtype=wp.vec3),
    out_pos: wp.array(dtype=wp.vec3),
    out_normal: wp.array(dtype=wp.vec3),
    out_vel: wp.array(dtype=wp.vec3),
):
    """As `place_markers`, after the marker's bending segment s (global index) moved it in the
    body frame: p' = R_s p + t_s, n' = R_s n (warpfib.beam.segment_transforms). The velocity is
    the rigid-body one of the deformed position; dw/dt is neglected (paper §3.2, 3b)."""
    m = wp.tid()
    b = marker_body[m]
    s = marker_segment[m]
    qs = segment_quat[s]
    q = body_quat[b]
    r = wp.quat_rotate(q, segment_offset[s] + wp.quat_rotate(qs, template_pos[m]))
    out_pos[m] = body_pos[b] + r
    out_normal[m] = wp.quat_rotate(q, wp.quat_rotate(qs, template_normal[m]))
    out_vel[m] = body_vel[b] + wp.cross(body_omega[b], r)
