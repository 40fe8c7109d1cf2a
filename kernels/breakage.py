"""Fibers that break (warpfib/breakage.py): the criterion and the split, one thread a body slot.

`detect` finds, per fiber, its most strained inner joint j (bending strain
eps_j = theta_j d / (2 h), theta_j the angle between the tangents of segments j - 1 and j) and,
where eps_j passes the fiber's strength, marks a cut: the slot of the new body is fixed by the
segment row it starts at (`Record.child_slot`), so the result does not depend on scheduling.
`split` then cuts each marked fiber in two (formulas: warpfib/breakage.py): the fragments'
frames, poses, velocities, masses, bending angles, rates and filtered loads, and the ranges.
"""

import warp as wp

from warpfib.kernels.bodies import FIXED, FREE, Constants, Cuts, Pose, State, turn
from warpfib.kernels.fiber import (
    Geometry,
    Loads,
    Rod,
    RodState,
    Shape,
    chain_start,
    rotation_vector,
    segment_centre,
    tangent,
    tangent_rate,
    tangent_slopes,
)

NOT_YET = wp.constant(-1)  # Record.step of a slot no break has filled
FRAME_PASSES = wp.constant(8)  # turns of a fragment's frame onto its mean axis (planar bending: one)


@wp.struct
class Record:
    """Per home fiber its strength (the strain its joints break at); per segment row the slot a
    body starting there takes; per slot the break that filled it: parent slot, step, joint (in
    the parent, 1 ... count - 1) and strain; breaks: [0] the breaks so far."""

    strength: wp.array(dtype=wp.float64)
    child_slot: wp.array(dtype=wp.int32)
    parent: wp.array(dtype=wp.int32)
    step: wp.array(dtype=int)
    joint: wp.array(dtype=wp.int32)
    strain: wp.array(dtype=wp.float64)
    breaks: wp.array(dtype=int)
    diameter: wp.float64


@wp.struct
class Bodies:
    """The rigid bodies a split rewrites (float64 state, constants, float32 pose, net gravity per
    slot) and per count c = 0 ... n a fiber of c segments' principal moments and net gravity
    (its mass: the fiber model's `Geometry.masses`)."""

    state: State
    constants: Constants
    pose: Pose
    gravity: wp.array(dtype=wp.vec3d)
    inertia: wp.array(dtype=wp.vec3d)
    net_gravity: wp.array(dtype=wp.vec3d)


@wp.func
def turn_between(a: wp.vec3d, b: wp.vec3d):
    """The angle between two unit tangents, atan2(|a x b|, a . b): accurate at small angles."""
    return wp.atan2(wp.length(wp.cross(a, b)), wp.dot(a, b))


@wp.kernel(enable_backward=False)
def detect(g: Geometry, state: RodState, record: Record, cuts: Cuts, clock: wp.array(dtype=int)):
    """cuts.child[b]: the slot of the body cut off fiber b at its most strained inner joint (the
    first of the largest) if that joint's strain passes the fiber's strength, else -1."""
    b = wp.tid()
    cuts.child[b] = -1
    n = g.segments.count[b]
    if n < 2:
        return
    first = g.segments.first[b]
    h = g.length / wp.float64(g.n)
    worst = wp.float64(0.0)
    joint = int(0)
    before = tangent(state.angle[first])
    for j in range(1, n):
        t = tangent(state.angle[first + j])
        strain = turn_between(before, t) * record.diameter / (wp.float64(2.0) * h)
        if strain > worst:
            worst = strain
            joint = j
        before = t
    if worst > record.strength[g.segments.home[first]]:
        k = record.child_slot[first + joint]
        cuts.child[b] = k
        record.parent[k] = b
        record.step[k] = clock[0]
        record.joint[k] = joint
        record.strain[k] = worst
        wp.atomic_add(record.breaks, 0, 1)


@wp.func
def tangent_of(t: wp.vec3d):
    """The angle vector psi of a unit tangent (the inverse of `tangent`, |psi| < pi)."""
    side = wp.vec2d(t[1], t[2])
    across = wp.length(side)
    if across == wp.float64(0.0):
        return wp.vec2d()
    return side * (wp.atan2(across, t[0]) / across)


@wp.func
def rate_of(psi: wp.vec2d, rate: wp.vec3d):
    """The angle rate giving the tangent rate `rate` at psi: the inverse of `tangent_rate` on the
    lateral components, psi' = (r - c (psi . psi') psi) / s, psi . psi' = psi . r / (s + c |psi|^2)."""
    k = tangent_slopes(psi)
    side = wp.vec2d(rate[1], rate[2])
    along = wp.dot(psi, side) / (k[0] + k[1] * wp.length_sq(psi))
    return (side - k[1] * along * psi) / k[0]


@wp.func
def mean_axis(g: Geometry, rod: Rod, state: RodState, first: int, n: int):
    """The turn Q of a fragment's frame (rows first ... first + n - 1, body frame of its parent)
    after which its angles psi' (of the tangents Q^T t) meet the frame condition of a free fiber
    of n segments, frame . psi' = 0: Q turns by the frame-weighted mean angle, pass by pass."""
    rows = rod.solve_row[n]  # the free kind's
    q = wp.quatd(wp.float64(0.0), wp.float64(0.0), wp.float64(0.0), wp.float64(1.0))
    for _ in range(FRAME_PASSES):
        mean = wp.vec2d()
        weight = wp.float64(0.0)
        for i in range(n):
            psi = tangent_of(wp.quat_rotate_inv(q, tangent(state.angle[first + i])))
            mean += rod.frame[rows + i] * psi
            weight += rod.frame[rows + i]
        q = wp.normalize(q * turn(rotation_vector(mean / weight)))
    return q


@wp.func
def world_inertia(q: wp.quatd, moments: wp.vec3d):
    r = wp.quat_to_matrix(q)
    return r * wp.diag(moments) * wp.transpose(r)


@wp.func
def place_body(
    g: Geometry, bodies: Bodies, b: int, x: wp.vec3d, q: wp.quatd, v: wp.vec3d, w: wp.vec3d, c: int, motion: int
):
    """Body slot b as a fiber of c segments at pose (x, q) moving at (v, w)."""
    bodies.state.position[b] = x
    bodies.state.quat[b] = q
    bodies.state.velocity[b] = v
    bodies.state.omega[b] = w
    bodies.pose.position[b] = wp.vec3(x)
    bodies.pose.quat[b] = wp.quat(q)
    bodies.pose.velocity[b] = wp.vec3(v)
    bodies.pose.omega[b] = wp.vec3(w)
    bodies.constants.mass[b] = g.masses[c]
    bodies.constants.inertia[b] = bodies.inertia[c]
    bodies.constants.motion[b] = motion
    bodies.gravity[b] = bodies.net_gravity[c]


@wp.kernel(enable_backward=False)
def split(
    g: Geometry,
    rod: Rod,
    state: RodState,
    shape: Shape,
    loads: Loads,
    bodies: Bodies,
    cuts: Cuts,
    record: Record,
):
    """Fiber b cut at joint j (`detect`) into b = its first j segments and the new body k = the
    rest: each fragment's frame Q (`mean_axis`; a clamped fiber's first fragment keeps its clamp
    frame), pose, centre-of-mass velocity, angular velocity (the parent's linear and angular
    momentum kept; warpfib/breakage.py), angles and rates in its frame, filtered loads turned
    into it, and the ranges rewritten."""
    b = wp.tid()
    k = cuts.child[b]
    if k < 0:
        return
    first = g.segments.first[b]
    n = g.segments.count[b]
    j = int(record.joint[k])
    h = g.length / wp.float64(g.n)
    half = wp.float64(0.5)
    clamped = g.clamped[b]
    x = bodies.state.position[b]
    q = bodies.state.quat[b]
    v = bodies.state.velocity[b]
    w = bodies.state.omega[b]
    # the segment centres and their rates in the parent's frame, summed per fragment
    start, start_rate = chain_start(g, state, b)
    edge = start
    edge_rate = start_rate
    centre_a = wp.vec3d()
    centre_b = wp.vec3d()
    rate_a = wp.vec3d()
    rate_b = wp.vec3d()
    for s in range(n):
        t, td, centre, rate = segment_centre(g, state, first + s, edge, edge_rate)
        if s < j:
            centre_a += centre
            rate_a += rate
        else:
            centre_b += centre
            rate_b += rate
        edge += h * t
        edge_rate += h * td
    count_b = n - j
    centre_a = centre_a / wp.float64(j)
    rate_a = rate_a / wp.float64(j)
    centre_b = centre_b / wp.float64(count_b)
    rate_b = rate_b / wp.float64(count_b)
    turn_b = mean_axis(g, rod, state, first + j, count_b)
    q_b = wp.normalize(q * turn_b)
    x_b = x + wp.quat_rotate(q, centre_b)
    v_b = v + wp.cross(w, wp.quat_rotate(q, centre_b)) + wp.quat_rotate(q, rate_b)
    turn_a = wp.quatd(wp.float64(0.0), wp.float64(0.0), wp.float64(0.0), wp.float64(1.0))
    if clamped == 0:
        turn_a = mean_axis(g, rod, state, first, j)
    q_a = wp.normalize(q * turn_a)
    if clamped != 0:  # the clamped fragment keeps the clamp's frame, its origin at its own middle
        x_a = x + wp.quat_rotate(q, wp.vec3d(half * (g.lengths[j] - g.lengths[n]), wp.float64(0.0), wp.float64(0.0)))
        v_a = wp.vec3d()
        w_a = wp.vec3d()
        # the free fragment turns with its segments' angular momentum about its centre
        spin = wp.vec3d()
        edge = start
        edge_rate = start_rate
        for s in range(n):
            t, td, centre, rate = segment_centre(g, state, first + s, edge, edge_rate)
            if s >= j:
                spin += wp.cross(centre - centre_b, rate - rate_b)
            edge += h * t
            edge_rate += h * td
        spin = wp.quat_rotate(q, spin) * g.masses[1]  # each segment weighs m / n
        w_b = wp.inverse(world_inertia(q_b, bodies.inertia[count_b])) * spin
    else:
        x_a = x + wp.quat_rotate(q, centre_a)
        v_a = v + wp.cross(w, wp.quat_rotate(q, centre_a)) + wp.quat_rotate(q, rate_a)
        # one angular velocity for both that keeps the parent's angular momentum about the origin
        m = bodies.constants.mass[b]
        kept = world_inertia(q, bodies.constants.inertia[b]) * w + m * wp.cross(x, v)
        kept -= g.masses[j] * wp.cross(x_a, v_a) + g.masses[count_b] * wp.cross(x_b, v_b)
        inertia = world_inertia(q_a, bodies.inertia[j]) + world_inertia(q_b, bodies.inertia[count_b])
        w_a = wp.inverse(inertia) * kept
        w_b = w_a
    # angles and rates in each fragment's frame (the tangents' rates relative to its own turn)
    for s in range(n):
        i = first + s
        psi = state.angle[i]
        t = tangent(psi)
        td = tangent_rate(psi, state.rate[i])
        frame = turn_a
        w_new = w_a
        if s >= j:
            frame = turn_b
            w_new = w_b
        td += wp.cross(wp.quat_rotate_inv(q, w - w_new), t)
        psi = tangent_of(wp.quat_rotate_inv(frame, t))
        state.angle[i] = psi
        state.rate[i] = rate_of(psi, wp.quat_rotate_inv(frame, td))
        state.load[i] = wp.quat_rotate_inv(frame, state.load[i])
    motion_a = FREE
    if clamped != 0:
        motion_a = FIXED
    place_body(g, bodies, b, x_a, q_a, v_a, w_a, j, motion_a)
    place_body(g, bodies, k, x_b, q_b, v_b, w_b, count_b, FREE)
    g.clamped[k] = 0
    shape.base_radius[k] = shape.base_radius[b]
    loads.inside_step[k] = loads.inside_step[b]
    g.segments.count[b] = j
    g.segments.first[k] = first + j
    g.segments.count[k] = count_b
    for s in range(j, n):
        g.segments.body[first + s] = k
