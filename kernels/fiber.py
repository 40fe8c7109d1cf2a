"""Bending of flexible cylinders on the device: one float64 thread a fiber (warpfib/fiber.py).

A fiber is a range of c segments of the run's (kernels/bodies.py `Segments`: first, count) of
length h = l/n along its body x1 axis, n and l the template's; per-segment arrays hold a row a
segment, edge arrays a row a segment (its lower edge) and then one a body (its end edge). A step reads the world-frame
segment forces of the fluid (and contacts) and the frame the markers were placed in, turns
them into body-frame loads without their rigid-body part (`body_loads`), and advances a model:

  rod_step     the geometrically exact inextensible rod (segment angles psi, linearly implicit);
               in a scene with contacts rod_load once a step, then rod_substep at each contact
               sub-step
  linear_step  the paper's linear quasistatic beam, relaxed ("linear") or not ("paper")

A shape kernel then writes what the markers, the contacts and the outputs read (`Shape`):
per segment the body-frame rigid motion p -> R_s p + offset_s and the velocity field of that
motion (v = velocity_s + omega_s x p), the edge points, and each body's contact capsule radius.
"""

import warp as wp

from warpfib.kernels.bodies import Segments, turn
from warpfib.kernels.coupling import fixed_vec3d

NO_STEP = wp.constant(2147483647)
# Entries of the int flags array of a fiber stage.
NONFINITE = wp.constant(0)  # first step with a non-finite load (NO_STEP while none)
STEEP = wp.constant(1)  # linear beam: first step with a segment slope >= 1 (NO_STEP while none)
COUNTED = wp.constant(2)  # the last step counted in OUT_OF_RANGE (-1 before any)
OUT_OF_RANGE = wp.constant(3)  # steps in which some fiber left its model's range (see warpfib/fiber.py)
CLIP_COUNTED = wp.constant(4)  # linear beams: the last step counted in CLIPPED (-1 before any)
CLIPPED = wp.constant(5)  # linear beams: steps in which some segment slope was clipped
FLAGS = 6

CAPSULE_SLACK = wp.constant(0.5)  # cells of capsule radius beyond the farthest edge point's lateral distance
STEEPEST_SINE_SQUARED = wp.constant(wp.float64(0.999999))  # linear beam: slopes clipped here (and flagged)


@wp.struct
class Geometry:
    """What both models share: the template's segments n and length l, per body slot clamped
    (0/1: a cantilever clamped at its x1 = -l_c/2 end), the fibers' ranges of segments; per count c = 1 ... n (index c) a fiber of c segments' length l_c,
    mass m_c and the line inertia of its segment masses about its centre, m_c l_c^2/12 (1 - 1/c^2);
    end_edges: the row of fiber 0's end edge (fiber b's: end_edges + b)."""

    n: int
    length: wp.float64
    clamped: wp.array(dtype=int)
    segments: Segments
    lengths: wp.array(dtype=wp.float64)
    masses: wp.array(dtype=wp.float64)
    line_inertias: wp.array(dtype=wp.float64)
    end_edges: int


@wp.struct
class Loads:
    """A step's loads: world-frame segment forces of the fluid and (touching != 0) the contacts,
    the body quaternions they were measured with, net gravity per body; body: the output.
    measured != 0 (the rod in liquid): `inside` holds the fluid's linear momentum inside each
    segment this step (fixed point, kernels/ibm.py), `inside_previous` the last one (world frame)
    and `inside_step` per fiber the step it was measured in."""

    fluid: wp.array(dtype=wp.vec3)
    contact: wp.array(dtype=wp.vec3)
    touching: int
    quat: wp.array(dtype=wp.quat)
    gravity: wp.array(dtype=wp.vec3d)
    body: wp.array(dtype=wp.vec3d)
    measured: int
    inside: wp.array2d(dtype=wp.int64)
    inside_previous: wp.array(dtype=wp.vec3d)
    inside_step: wp.array(dtype=int)


@wp.struct
class Shape:
    """The bent shape, body frame: per segment offset, quat (float32, for the markers), velocity
    and omega (the segment's velocity field v = velocity + omega x p); per edge its point; per
    body the contact capsule radius, base_radius (the straight template's) plus the slack."""

    offset: wp.array(dtype=wp.vec3)
    quat: wp.array(dtype=wp.quat)
    velocity: wp.array(dtype=wp.vec3)
    omega: wp.array(dtype=wp.vec3)
    edge: wp.array(dtype=wp.vec3d)
    base_radius: wp.array(dtype=float)
    capsule_radius: wp.array(dtype=float)


@wp.struct
class Rod:
    """The rod's constants: joint stiffness EI/h and clamp stiffness 2 EI/h, segment mass and turning
    inertia (about its centre), the load filter's beta = C/gamma, the time step dt (lattice
    steps: 1, or a contact sub-step's share), per end kind k (0 free, 1 clamped) and count c the
    (c, c + 1) constrained inverse `solve` of M0/dt^2 + K and the frame condition `frame` (free
    fibers: frame . psi = 0), from row solve_row[k (n + 1) + c] on, the joint angle beyond which
    a step counts."""

    stiffness: wp.float64
    clamp_stiffness: wp.float64
    segment_mass: wp.float64
    segment_inertia: wp.float64
    beta: wp.float64
    dt: wp.float64
    solve: wp.array2d(dtype=wp.float64)
    frame: wp.array(dtype=wp.float64)
    solve_row: wp.array(dtype=int)
    joint_limit: wp.float64


@wp.struct
class RodState:
    """Per segment: the lateral angle vector psi = (psi2, psi3), its rate, and the filtered load
    (body frame) the rod bends under."""

    angle: wp.array(dtype=wp.vec2d)
    rate: wp.array(dtype=wp.vec2d)
    load: wp.array(dtype=wp.vec3d)


@wp.struct
class Linear:
    """The linear beam, per count c from rows response_row[c] and edge_row[c] on: response (c, c)
    maps body-frame lateral segment forces to the quasistatic nodal deflection
    (BeamOperator.response / (EI h)); edge_map (c + 1, c) nodes to edges; the relaxation toward
    the quasistatic deflection (1: none, the deflection is the quasistatic one, as in the
    paper); |dw| beyond which a step counts."""

    response: wp.array2d(dtype=wp.float64)
    edge_map: wp.array2d(dtype=wp.float64)
    response_row: wp.array(dtype=int)
    edge_row: wp.array(dtype=int)
    relaxation: wp.float64
    deflection_limit: wp.float64


@wp.func
def straight_x(g: Geometry, c: int, j: wp.float64):
    """x1 of a straight fiber of c segments at j segment lengths from its x1 = -l_c/2 end."""
    return g.lengths[c] * (j / wp.float64(c) - wp.float64(0.5))


@wp.func
def edge_row(g: Geometry, b: int, j: int):
    """The row of fiber b's edge j = 0 ... c: segment j's lower edge, or the fiber's end edge."""
    if j < g.segments.count[b]:
        return g.segments.first[b] + j
    return g.end_edges + b


@wp.func
def lateral(v: wp.vec3d):
    return wp.vec2d(v[1], v[2])


@wp.func
def count_step(flags: wp.array(dtype=int), step: int, last: int, count: int):
    """Count `step` once in flags[count], however many fibers flag it (flags[last]: the last counted)."""
    if wp.atomic_max(flags, last, step) < step:
        wp.atomic_add(flags, count, 1)


@wp.func
def body_loads(g: Geometry, loads: Loads, b: int, step: int, flags: wp.array(dtype=int)):
    """loads.body of fiber b: its segment forces in the body frame, plus 1/n of net gravity, minus
    the rigid-body part (free fibers; paper Eqs. 1-2 times the segment length):

        F'_i = R^T F_i + R^T G / n - (m / n) (du/dt + dw/dt x x_i e1),
        du/dt = (sum_i R^T F_i + R^T G) / m,   lateral dw/dt = tau / I_line,   tau = sum_i x_i e1 x R^T F_i,

    with x_i the straight segment centres, n = c and m = m_c its count's: the accelerations
    consistent with the instantaneous forces, so that sum_i F'_i = 0 and
    sum_i x_i F'_i,lateral = 0 (the lag of the damped body update does not bend). Clamped fibers
    do not move: F'_i = R^T F_i + R^T G / n. measured != 0: F_i includes the change of the
    fluid momentum inside segment i since the last step, I_i - I_i,prev (Kempe & Froehlich, as
    the body update's), once a last step's exists."""
    n = g.segments.count[b]
    base = g.segments.first[b]
    q = wp.quatd(loads.quat[b])
    known = int(0)
    if loads.measured != 0:
        if loads.inside_step[b] == step - 1:
            known = 1
        loads.inside_step[b] = step
    total = wp.vec3d()
    for i in range(n):
        f = wp.vec3d(loads.fluid[base + i])
        if loads.touching != 0:
            f += wp.vec3d(loads.contact[base + i])
        if loads.measured != 0:
            inside = fixed_vec3d(loads.inside, base + i)
            if known != 0:
                f += inside - loads.inside_previous[base + i]
            loads.inside_previous[base + i] = inside
        f = wp.quat_rotate_inv(q, f)
        loads.body[base + i] = f
        total += f
    if not wp.isfinite(total):
        wp.atomic_min(flags, NONFINITE, step)
    remove_rigid_part(g, loads, b, wp.quat_rotate_inv(q, loads.gravity[b]))


@wp.func
def contact_loads(g: Geometry, loads: Loads, b: int, step: int, flags: wp.array(dtype=int)):
    """loads.body of fiber b: its contact forces alone (world frame, loads.contact) in the body
    frame of loads.quat, minus their rigid-body part (`remove_rigid_part`, no gravity)."""
    base = g.segments.first[b]
    q = wp.quatd(loads.quat[b])
    total = wp.vec3d()
    for i in range(g.segments.count[b]):
        f = wp.quat_rotate_inv(q, wp.vec3d(loads.contact[base + i]))
        loads.body[base + i] = f
        total += f
    if not wp.isfinite(total):
        wp.atomic_min(flags, NONFINITE, step)
    remove_rigid_part(g, loads, b, wp.vec3d())


@wp.func
def remove_rigid_part(g: Geometry, loads: Loads, b: int, gravity: wp.vec3d):
    """loads.body_i += G/n - (m/n)(du/dt + dw/dt x x_i e1) with the accelerations of the body-frame
    loads and G (`body_loads`, n the fiber's count); clamped fibers add G/n only."""
    n = g.segments.count[b]
    base = g.segments.first[b]
    total = wp.vec3d()
    moment2 = wp.float64(0.0)
    moment3 = wp.float64(0.0)
    for i in range(n):
        f = loads.body[base + i]
        total += f
        x = straight_x(g, n, wp.float64(i) + wp.float64(0.5))
        moment2 -= x * f[2]
        moment3 += x * f[1]
    acceleration = wp.vec3d()
    turn2 = wp.float64(0.0)
    turn3 = wp.float64(0.0)
    if g.clamped[b] == 0:
        acceleration = (total + gravity) / g.masses[n]
        if n > 1:  # one segment (a fragment) has no line inertia and no moment
            turn2 = moment2 / g.line_inertias[n]
            turn3 = moment3 / g.line_inertias[n]
    share = wp.float64(1.0) / wp.float64(n)
    for i in range(n):
        x = straight_x(g, n, wp.float64(i) + wp.float64(0.5))
        rigid = acceleration + wp.vec3d(wp.float64(0.0), turn3 * x, -turn2 * x)
        loads.body[base + i] = loads.body[base + i] + share * (gravity - g.masses[n] * rigid)


# --- the rod --------------------------------------------------------------------------------


@wp.func
def sinc(a: wp.float64):
    """sin(a)/a, smooth at 0."""
    if a < wp.float64(1e-4):
        return wp.float64(1.0) - a * a / wp.float64(6.0)
    return wp.sin(a) / a


@wp.func
def tangent(psi: wp.vec2d):
    """t = (cos|psi|, sin|psi| psi/|psi|): the unit tangent of a segment turned by |psi| from e1."""
    a = wp.length(psi)
    s = sinc(a)
    return wp.vec3d(wp.cos(a), s * psi[0], s * psi[1])


@wp.func
def tangent_slopes(psi: wp.vec2d):
    """(s, c) with dt/dpsi = [-s psi^T; s I + c psi psi^T]: s = sin(a)/a, c = (a cos a - sin a)/a^3."""
    a = wp.length(psi)
    c = wp.float64(-1.0) / wp.float64(3.0) + a * a / wp.float64(30.0)
    if a >= wp.float64(1e-3):
        c = (a * wp.cos(a) - wp.sin(a)) / (a * a * a)
    return wp.vec2d(sinc(a), c)


@wp.func
def tangent_rate(psi: wp.vec2d, rate: wp.vec2d):
    """(dt/dpsi) rate: the rate of `tangent`."""
    k = tangent_slopes(psi)
    along = wp.dot(psi, rate)
    side = k[0] * rate + k[1] * along * psi
    return wp.vec3d(-k[0] * along, side[0], side[1])


@wp.func
def tangent_load(psi: wp.vec2d, load: wp.vec3d):
    """(dt/dpsi)^T load: the generalised force of a load on a segment's tangent."""
    k = tangent_slopes(psi)
    side = lateral(load)
    return -k[0] * load[0] * psi + k[0] * side + k[1] * wp.dot(psi, side) * psi


@wp.func
def rotation_vector(psi: wp.vec2d):
    """phi = e1 x psi-direction times |psi|: the turn that takes e1 to tangent(psi)."""
    return wp.vec3d(wp.float64(0.0), -psi[1], psi[0])


@wp.func
def spatial_rate(psi: wp.vec2d, rate: wp.vec2d):
    """Angular velocity of a segment at psi turning at `rate`: the left Jacobian of SO(3) at
    phi = rotation_vector(psi) applied to its rate, v + (1 - cos a)/a^2 phi x v
    + (a - sin a)/a^3 phi x (phi x v), a = |phi|."""
    phi = rotation_vector(psi)
    v = rotation_vector(rate)
    a = wp.length(phi)
    c1 = wp.float64(0.5) - a * a / wp.float64(24.0)
    c2 = wp.float64(1.0) / wp.float64(6.0) - a * a / wp.float64(120.0)
    if a >= wp.float64(1e-3):
        c1 = (wp.float64(1.0) - wp.cos(a)) / (a * a)
        c2 = (a - wp.sin(a)) / (a * a * a)
    across = wp.cross(phi, v)
    return v + c1 * across + c2 * wp.cross(phi, across)


@wp.func
def filter_loads(g: Geometry, rod: Rod, loads: Loads, state: RodState, b: int):
    """state.load = (loads.body + beta state.load) / (1 + beta) on fiber b: the virtual-mass filter."""
    first = g.segments.first[b]
    for i in range(g.segments.count[b]):
        k = first + i
        state.load[k] = (loads.body[k] + rod.beta * state.load[k]) / (wp.float64(1.0) + rod.beta)


@wp.func
def advance_rod(
    g: Geometry,
    rod: Rod,
    loads: Loads,
    state: RodState,
    work: wp.array(dtype=wp.vec2d),
    b: int,
    unfiltered: int,
    step: int,
    flags: wp.array(dtype=int),
):
    """One linearly implicit Euler (sub-)step of fiber b, dt = rod.dt lattice steps, under the
    filtered load state.load plus (unfiltered != 0) loads.body (formulas: warpfib/fiber.py):

        (M0/dt^2 + K) dpsi = Q(psi, F) - K psi + M0 psi'/dt     (+ frame . psi_new = 0)
        psi' = dpsi/dt,  psi += dpsi

    Q_s = h (dt_s/dpsi_s)^T [F_s/2 + sum_{i>s} F_i - ((n - s - 1/2)/n) sum_i F_i (free)];
    M0 v = m_s h^2 A^T A v + J v with (A v)_i = sum_{j<i} v_j + v_i/2 (minus its mean: free), done
    with two running sums, n the fiber's count c; work holds A v, then the right-hand side (a row
    a segment, then the constraint's at the fiber's end-edge row); rod.solve is the inverse for
    this dt and count. The flags record `step` (kernels/clock.py)."""
    n = g.segments.count[b]
    base = g.segments.first[b]
    wbase = base
    last = g.end_edges + b  # the constraint's row of work
    rows = rod.solve_row[g.clamped[b] * (g.n + 1) + n]
    h = g.length / wp.float64(g.n)
    half = wp.float64(0.5)
    # work = A v: centre displacements of the segment rates
    running = wp.vec2d()
    mean = wp.vec2d()
    for i in range(n):
        v = state.rate[base + i]
        work[wbase + i] = running + half * v
        mean += running + half * v
        running += v
    if g.clamped[b] == 0:
        mean = mean / wp.float64(n)
        for i in range(n):
            work[wbase + i] = work[wbase + i] - mean
    total = wp.vec3d()
    for i in range(n):
        total += state.load[base + i]
        if unfiltered != 0:
            total += loads.body[base + i]
    beyond = wp.vec3d()  # sum of the loads on segments past s
    moved = wp.vec2d()  # sum of (A v)_i past s
    constraint = wp.vec2d()  # -frame . psi: what brings the frame back to frame . psi = 0
    for k in range(n):
        s = n - 1 - k
        f = state.load[base + s]
        if unfiltered != 0:
            f += loads.body[base + s]
        arm = beyond + half * f
        if g.clamped[b] == 0:
            arm -= ((wp.float64(n - s) - half) / wp.float64(n)) * total
        beyond += f
        u = work[wbase + s]
        inertia = (rod.segment_mass * h * h * (moved + half * u) + rod.segment_inertia * state.rate[base + s]) / rod.dt
        moved += u
        psi = state.angle[base + s]
        elastic = wp.vec2d()
        if s > 0:
            elastic += rod.stiffness * (psi - state.angle[base + s - 1])
        elif g.clamped[b] != 0:
            elastic += rod.clamp_stiffness * psi
        if s < n - 1:
            elastic -= rod.stiffness * (state.angle[base + s + 1] - psi)
        work[wbase + s] = h * tangent_load(psi, arm) - elastic + inertia
        constraint -= rod.frame[rows + s] * psi
    work[last] = constraint
    open_joint = int(0)
    previous = wp.vec2d()
    for s in range(n):
        change = wp.vec2d()
        for j in range(n):
            change += rod.solve[rows + s, j] * work[wbase + j]
        change += rod.solve[rows + s, n] * work[last]
        state.rate[base + s] = change / rod.dt
        psi = state.angle[base + s] + change
        state.angle[base + s] = psi
        if s > 0 and wp.length(psi - previous) > rod.joint_limit:
            open_joint = 1
        previous = psi
    if open_joint != 0:
        count_step(flags, step, COUNTED, OUT_OF_RANGE)


@wp.kernel(enable_backward=False)
def rod_step(
    g: Geometry,
    rod: Rod,
    loads: Loads,
    state: RodState,
    work: wp.array(dtype=wp.vec2d),
    clock: wp.array(dtype=int),
    flags: wp.array(dtype=int),
):
    """A whole step of fiber b (rod.dt = 1): its loads (`body_loads`, contacts included),
    filtered, then `advance_rod`."""
    b = wp.tid()
    if g.segments.count[b] == 0:  # an empty slot
        return
    body_loads(g, loads, b, clock[0], flags)
    filter_loads(g, rod, loads, state, b)
    advance_rod(g, rod, loads, state, work, b, 0, clock[0], flags)


@wp.kernel(enable_backward=False)
def rod_load(
    g: Geometry, rod: Rod, loads: Loads, state: RodState, clock: wp.array(dtype=int), flags: wp.array(dtype=int)
):
    """The step's filtered load of fiber b (`body_loads` without contacts) for its sub-steps."""
    b = wp.tid()
    if g.segments.count[b] == 0:  # an empty slot
        return
    body_loads(g, loads, b, clock[0], flags)
    filter_loads(g, rod, loads, state, b)


@wp.kernel(enable_backward=False)
def rod_substep(
    g: Geometry,
    rod: Rod,
    loads: Loads,
    state: RodState,
    work: wp.array(dtype=wp.vec2d),
    clock: wp.array(dtype=int),
    flags: wp.array(dtype=int),
):
    """One sub-step of fiber b (rod.dt < 1): the filtered load plus this sub-step's contact
    loads (`contact_loads`), unfiltered as in the body update, then `advance_rod`."""
    b = wp.tid()
    if g.segments.count[b] == 0:  # an empty slot
        return
    contact_loads(g, loads, b, clock[0], flags)
    advance_rod(g, rod, loads, state, work, b, 1, clock[0], flags)


@wp.func
def straight_point(g: Geometry, c: int, j: wp.float64):
    return wp.vec3d(straight_x(g, c, j), wp.float64(0.0), wp.float64(0.0))


@wp.func
def template_centre(g: Geometry, i: int):
    """The centre of segment row i in its home fiber's straight template (body frame): where its
    markers' template points are about. A fragment's segments keep their home's template."""
    home = g.segments.home[i]
    return straight_point(g, g.segments.template_count[home], wp.float64(g.segments.index[i]) + wp.float64(0.5))


@wp.func
def write_segment(g: Geometry, shape: Shape, b: int, s: int, moved: wp.vec3d, q: wp.quatd):
    """Segment s of fiber b turned by q about its template centre c, which moves by `moved`: the
    offset is moved + c - R c, exactly 0 for a straight segment in place."""
    i = g.segments.first[b] + s
    straight = template_centre(g, i)
    shape.offset[i] = wp.vec3(moved + (straight - wp.quat_rotate(q, straight)))
    shape.quat[i] = wp.quat(q)


@wp.func
def write_capsule(shape: Shape, b: int, reach: wp.float64):
    """Capsule radius of body b whose edge points lie within `reach` of its x1 axis."""
    shape.capsule_radius[b] = shape.base_radius[b] + float(reach) + CAPSULE_SLACK


@wp.func
def segment_centre(g: Geometry, state: RodState, i: int, edge: wp.vec3d, edge_rate: wp.vec3d):
    """(tangent t, its rate, centre edge + h t / 2, its rate) of segment row i from its lower edge."""
    half = wp.float64(0.5) * g.length / wp.float64(g.n)
    t = tangent(state.angle[i])
    td = tangent_rate(state.angle[i], state.rate[i])
    return t, td, edge + half * t, edge_rate + half * td


@wp.func
def chain_start(g: Geometry, state: RodState, b: int):
    """(x_0, dx_0/dt) of fiber b's edges: (-l_c/2, 0, 0) at rest if clamped, else the x_0 that
    puts the mean of the segment centres on the body origin."""
    n = g.segments.count[b]
    base = g.segments.first[b]
    h = g.length / wp.float64(g.n)
    half = wp.float64(0.5)
    if g.clamped[b] != 0:
        return wp.vec3d(-half * g.lengths[n], wp.float64(0.0), wp.float64(0.0)), wp.vec3d()
    x = wp.vec3d()
    xd = wp.vec3d()
    centres = wp.vec3d()
    rates = wp.vec3d()
    for s in range(n):
        t = tangent(state.angle[base + s])
        td = tangent_rate(state.angle[base + s], state.rate[base + s])
        centres += x + half * h * t
        rates += xd + half * h * td
        x += h * t
        xd += h * td
    return -centres / wp.float64(n), -rates / wp.float64(n)


@wp.kernel(enable_backward=False)
def rod_shape(g: Geometry, state: RodState, shape: Shape):
    """Edges x_{j+1} = x_j + h t_j from x_0 = (-l/2, 0, 0) (clamped) or from the x_0 that puts the
    mean of the segment centres c_s = x_s + h t_s / 2 on the body origin (free); the segment turn
    is exp([phi_s]) (`rotation_vector`), its velocity field has omega_s = `spatial_rate` and
    velocity_s = dc_s/dt - omega_s x c_s. Two passes: the first finds the mean."""
    b = wp.tid()
    if g.segments.count[b] == 0:  # an empty slot
        return
    n = g.segments.count[b]
    base = g.segments.first[b]
    h = g.length / wp.float64(g.n)
    half = wp.float64(0.5)
    x, xd = chain_start(g, state, b)
    reach = wp.float64(0.0)
    for s in range(n):
        shape.edge[edge_row(g, b, s)] = x
        reach = wp.max(reach, wp.length(lateral(x)))
        psi = state.angle[base + s]
        rate = state.rate[base + s]
        t = tangent(psi)
        td = tangent_rate(psi, rate)
        centre = x + half * h * t
        omega = spatial_rate(psi, rate)
        write_segment(g, shape, b, s, centre - template_centre(g, base + s), turn(rotation_vector(psi)))
        shape.velocity[base + s] = wp.vec3(xd + half * h * td - wp.cross(omega, centre))
        shape.omega[base + s] = wp.vec3(omega)
        x += h * t
        xd += h * td
    shape.edge[edge_row(g, b, n)] = x
    write_capsule(shape, b, wp.max(reach, wp.length(lateral(x))))


# --- the linear beam ------------------------------------------------------------------------


@wp.kernel(enable_backward=False)
def linear_step(
    g: Geometry,
    beam: Linear,
    loads: Loads,
    deflection: wp.array(dtype=wp.vec2d),
    clock: wp.array(dtype=int),
    flags: wp.array(dtype=int),
):
    """w += r (w_qs - w), w_qs = response . lateral loads (paper Eqs. 3-4 through one matrix);
    r = 1 sets w = w_qs."""
    b = wp.tid()
    if g.segments.count[b] == 0:  # an empty slot
        return
    body_loads(g, loads, b, clock[0], flags)
    n = g.segments.count[b]
    base = g.segments.first[b]
    rows = beam.response_row[n]
    for s in range(n):
        quasistatic = wp.vec2d()
        for j in range(n):
            quasistatic += beam.response[rows + s, j] * lateral(loads.body[base + j])
        w = quasistatic
        if beam.relaxation < wp.float64(1.0):
            w = deflection[base + s] + beam.relaxation * (quasistatic - deflection[base + s])
        deflection[base + s] = w


@wp.func
def slope(g: Geometry, shape: Shape, b: int, s: int, h: wp.float64):
    """Lateral rise per x1 of fiber b's segment s."""
    return (lateral(shape.edge[edge_row(g, b, s + 1)]) - lateral(shape.edge[edge_row(g, b, s)])) / h


@wp.kernel(enable_backward=False)
def linear_shape(
    g: Geometry,
    beam: Linear,
    deflection: wp.array(dtype=wp.vec2d),
    shape: Shape,
    clock: wp.array(dtype=int),
    count: int,
    flags: wp.array(dtype=int),
):
    """Paper Fig. 3: edge deflections w_e = edge_map w; segment s turns by arcsin|sigma_s|,
    sigma_s = (w_e,s+1 - w_e,s)/h, the shortest turn taking e1 to (sqrt(1 - |sigma|^2), sigma), in
    half-angle form; edges keep w_e and shift along x1 by the accumulated shortening
    h (1 - cos), counted from x1 = 0 (free: the centreline point there stays) or from the clamp.
    count != 0 (a step, not a set-up): records the first step with a slope |sigma| >= 1 and counts
    the steps with one (the slope is clipped; warpfib/fiber.py decides whether that stops the run)
    and the steps where some |dw| exceeds the limit (the clock's step)."""
    b = wp.tid()
    if g.segments.count[b] == 0:  # an empty slot
        return
    step = clock[0]
    n = g.segments.count[b]
    base = g.segments.first[b]
    rows = beam.edge_row[n]
    h = g.length / wp.float64(g.n)
    one = wp.float64(1.0)
    for j in range(n + 1):
        w = wp.vec2d()
        for i in range(n):
            w += beam.edge_map[rows + j, i] * deflection[base + i]
        # x1: the shortening before j, for now
        shape.edge[edge_row(g, b, j)] = wp.vec3d(wp.float64(0.0), w[0], w[1])
    shortening = wp.float64(0.0)
    for s in range(n):
        sine_squared = wp.length_sq(slope(g, shape, b, s, h))
        if sine_squared >= STEEPEST_SINE_SQUARED:
            if count != 0:
                wp.atomic_min(flags, STEEP, step)
                count_step(flags, step, CLIP_COUNTED, CLIPPED)
            sine_squared = STEEPEST_SINE_SQUARED
        # 1 - cos as sin^2/(1 + cos): no cancellation, exactly 0 when straight
        shortening += h * sine_squared / (one + wp.sqrt(one - sine_squared))
        e = shape.edge[edge_row(g, b, s + 1)]
        shape.edge[edge_row(g, b, s + 1)] = wp.vec3d(shortening, e[1], e[2])
    held = wp.float64(0.0)  # the shortening up to the point that stays
    if g.clamped[b] == 0:
        held = wp.float64(0.5) * (shape.edge[edge_row(g, b, n // 2)][0] + shape.edge[edge_row(g, b, (n + 1) // 2)][0])
    reach = wp.float64(0.0)
    for j in range(n + 1):
        e = shape.edge[edge_row(g, b, j)]
        shape.edge[edge_row(g, b, j)] = wp.vec3d(straight_x(g, n, wp.float64(j)) + held - e[0], e[1], e[2])
        reach = wp.max(reach, wp.length(lateral(e)))
    write_capsule(shape, b, reach)
    for s in range(n):
        sigma = slope(g, shape, b, s, h)
        sine_squared = wp.length_sq(sigma)
        if sine_squared > STEEPEST_SINE_SQUARED:  # the clipped turn, a unit quaternion: the segment stays rigid
            sigma *= wp.sqrt(STEEPEST_SINE_SQUARED / sine_squared)
            sine_squared = STEEPEST_SINE_SQUARED
        half_cos = wp.sqrt(wp.float64(0.5) * (one + wp.sqrt(one - sine_squared)))
        q = wp.quatd(
            wp.float64(0.0), -wp.float64(0.5) * sigma[1] / half_cos, wp.float64(0.5) * sigma[0] / half_cos, half_cos
        )
        moved = shape.edge[edge_row(g, b, s)] - straight_point(g, n, wp.float64(s))
        moved += shape.edge[edge_row(g, b, s + 1)] - straight_point(g, n, wp.float64(s + 1))
        write_segment(g, shape, b, s, wp.float64(0.5) * moved, q)
    if count != 0:
        middle = wp.float64(0.5) * (
            lateral(shape.edge[edge_row(g, b, n // 2)]) + lateral(shape.edge[edge_row(g, b, (n + 1) // 2)])
        )
        ends = wp.float64(0.5) * (lateral(shape.edge[edge_row(g, b, 0)]) + lateral(shape.edge[edge_row(g, b, n)]))
        if wp.length(middle - ends) > beam.deflection_limit:
            count_step(flags, step, COUNTED, OUT_OF_RANGE)
