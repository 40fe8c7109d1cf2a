"""Contact device code: bounding-capsule pre-check, hash-grid marker pairs, Table 2 forces.

Derksen (2020) Table 2, lattice units. A marker at x with outward unit normal n stands for the
point x* = x + r n of the true surface (r: the immersed-boundary retraction). For points i, j on
different bodies with normals n_i, n_j and velocities u_i, u_j:

    d    = x*_j - x*_i                    (nearest periodic image)
    n^   = (n_i - n_j) / |n_i - n_j|      points from i towards j for facing surfaces
    delta   = d . n^                      normal distance (< 0: the surfaces overlap)
    delta_x = |d - delta n^|              lateral distance
    w    = (lam - delta_x) / lam          lateral weight (the table's |delta_x - lam| / lam)
    du   = u_j - u_i,  du_n = (du . n^) n^,  du_t = du - du_n   (u: the markers' velocities; that
                                          of x* differs by r w x n, a negligible ~0.3 |w|)
    delta* = max(delta, delta_sat)

Force on i where delta_x < lam (on j the opposite):

    elastic              -k (delta0 - delta) w n^              if delta < delta0
    normal lubrication   kn (1/delta* - 1/delta_d) w du_n      if delta < delta_d
    tangential lubr.     kt (1/delta* - 1/delta_d) w du_t      if delta < delta_d

-n^ is the table's (n_j - n_i)/|n_j - n_i|: the spring pushes i away from j; the lubrication
forces drag i along with j, opposing the relative motion. Points whose normals are parallel
(|n_i - n_j| < PARALLEL) do not face each other and get no force. A wall is the point j at the
foot of x*_i on the wall plane, with n_j the wall's normal into the domain and u_j its velocity.

A pair gets a force only within the reach |d| < sqrt(delta_d^2 + lam^2) (which holds
|delta| < delta_d and delta_x < lam; overlaps deeper go unseen), so pairs are searched within it
(plus any skin): without that cut a wider search would let rim markers of one body, whose
normals tilt apart, read a large negative delta and push hard. Both forces of a pair
act at the midpoint of x*_i and x*_j; torques are about each body's centre, so a pair adds no
net torque.

Bodies are indexed 0..n-1; index n is the obstacle (e.g. the impeller), whose markers never
sit in the hash grid: they query it. A pair is (i, j) with i a particle marker and j a particle
marker, or j = -1 - k for obstacle marker k.
"""

import warp as wp

from warpfib.kernels import fixed_point

BIG = wp.constant(1.0e30)
PARALLEL = wp.constant(1.0e-4)
MAX_NEIGHBOURS = wp.constant(32)  # capsules listed per body (a body with more keeps all its markers)

# Slots of the per-step counter array (cleared by the host each step).
NEAR_BODY = wp.constant(0)  # bodies whose capsule lies within reach of another capsule
NEAR_WALL = wp.constant(1)  # bodies whose capsule lies within reach of a wall
NEAR_OBSTACLE = wp.constant(2)  # 1 if the obstacle's capsule lies within reach of a body's
ACTIVE_PAIRS = wp.constant(3)  # marker pairs with a non-zero force
WALL_CONTACTS = wp.constant(4)  # marker-wall contacts with a non-zero force
COUNTERS = 5

# Slots of the extremes array (reset by the host when it reads them).
SMALLEST_GAP = wp.constant(0)
LARGEST_FORCE = wp.constant(1)
CLOSEST = wp.constant(2)  # smallest distance between the two true-surface points of a contact


@wp.struct
class ContactLaw:
    """The coefficients of Table 2, and the reach sqrt(delta_d^2 + lam^2) beyond which a pair has no force."""

    k: float
    delta0: float
    lam: float
    kn: float
    delta_d: float
    delta_sat: float
    kt: float
    reach: float


@wp.struct
class ContactDomain:
    """Domain size (cells), periodic axes (1/0) and the pair search reach."""

    size: wp.vec3
    periodic: wp.vec3i
    reach: float


@wp.struct
class Capsule:
    """Axis segment a-b and radius: a body's true surface lies inside."""

    a: wp.vec3
    b: wp.vec3
    radius: float


@wp.struct
class SurfaceMarkers:
    """World-frame markers of one set (particles or obstacle) and the contact loads on them
    (fixed point, kernels/fixed_point.py: a marker's pairs add up the same on every run)."""

    position: wp.array(dtype=wp.vec3)
    normal: wp.array(dtype=wp.vec3)
    velocity: wp.array(dtype=wp.vec3)
    body: wp.array(dtype=wp.int32)
    retraction: float
    force: wp.array2d(dtype=wp.int64)
    torque: wp.array2d(dtype=wp.int64)


@wp.func
def nearest_image(d: wp.vec3, dom: ContactDomain):
    out = wp.vec3(d)
    for k in range(3):
        if dom.periodic[k] != 0:
            out[k] = d[k] - dom.size[k] * wp.round(d[k] / dom.size[k])
    return out


@wp.func
def wrap_into_domain(x: wp.vec3, dom: ContactDomain):
    """x moved into [0, L) along periodic axes."""
    out = wp.vec3(x)
    for k in range(3):
        if dom.periodic[k] != 0:
            out[k] = x[k] - dom.size[k] * wp.floor(x[k] / dom.size[k])
    return out


@wp.func
def surface_point(m: SurfaceMarkers, i: int):
    return m.position[i] + m.retraction * m.normal[i]


@wp.func
def table2_force(d: wp.vec3, n_i: wp.vec3, n_j: wp.vec3, du: wp.vec3, law: ContactLaw):
    """Force on i from j (module docstring), its normal distance delta and 1 if it is non-zero."""
    facing = n_i - n_j
    size = wp.length(facing)
    if size < PARALLEL or wp.length(d) >= law.reach:
        return wp.vec3(), BIG, 0
    nh = facing / size
    delta = wp.dot(d, nh)
    lateral = wp.length(d - delta * nh)
    if lateral >= law.lam or delta >= law.delta_d:
        return wp.vec3(), delta, 0
    w = (law.lam - lateral) / law.lam
    f = wp.vec3()
    if delta < law.delta0:
        f = -law.k * (law.delta0 - delta) * w * nh
    c = (1.0 / wp.max(delta, law.delta_sat) - 1.0 / law.delta_d) * w
    du_n = wp.dot(du, nh) * nh
    f += c * (law.kn * du_n + law.kt * (du - du_n))
    return f, delta, 1


@wp.func
def segment_distance(p1: wp.vec3, q1: wp.vec3, p2: wp.vec3, q2: wp.vec3):
    """Distance between segments p1-q1 and p2-q2 (Ericson, Real-Time Collision Detection 5.1.9)."""
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = wp.dot(d1, d1)
    e = wp.dot(d2, d2)
    f = wp.dot(d2, r)
    s = float(0.0)
    t = float(0.0)
    eps = 1.0e-12
    if a <= eps and e > eps:
        t = wp.clamp(f / e, 0.0, 1.0)
    elif a > eps:
        c = wp.dot(d1, r)
        if e <= eps:
            s = wp.clamp(-c / a, 0.0, 1.0)
        else:
            b = wp.dot(d1, d2)
            denom = a * e - b * b
            if denom > eps:
                s = wp.clamp((b * f - c * e) / denom, 0.0, 1.0)
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = wp.clamp(-c / a, 0.0, 1.0)
            elif t > 1.0:
                t = 1.0
                s = wp.clamp((b - c) / a, 0.0, 1.0)
    return wp.length(p1 + s * d1 - p2 - t * d2)


@wp.func
def body_capsule(
    b: int,
    body_pos: wp.array(dtype=wp.vec3),
    body_quat: wp.array(dtype=wp.quat),
    half_length: wp.array(dtype=float),
    radius: wp.array(dtype=float),
    obstacle: Capsule,
):
    """Capsule of body b along its body x axis; b = n is the obstacle."""
    if b == half_length.shape[0]:
        return obstacle
    axis = wp.quat_rotate(body_quat[b], wp.vec3(half_length[b], 0.0, 0.0))
    c = Capsule()
    c.a = body_pos[b] - axis
    c.b = body_pos[b] + axis
    c.radius = radius[b]
    return c


@wp.func
def capsule_gap(c1: Capsule, c2: Capsule, dom: ContactDomain):
    """Smallest gap between two capsules over the nearest periodic image and its neighbours
    (a long body can come closest through a neighbour in a short periodic box)."""
    m1 = 0.5 * (c1.a + c1.b)
    m2 = 0.5 * (c2.a + c2.b)
    nearest = nearest_image(m2 - m1, dom) - (m2 - m1)
    p = dom.periodic
    best = float(BIG)
    for sz in range(-p[2], p[2] + 1):
        for sy in range(-p[1], p[1] + 1):
            for sx in range(-p[0], p[0] + 1):
                shift = nearest + wp.cw_mul(wp.vec3(float(sx), float(sy), float(sz)), dom.size)
                best = wp.min(best, segment_distance(c1.a, c1.b, c2.a + shift, c2.b + shift))
    return best - c1.radius - c2.radius


@wp.func
def point_capsule(x: wp.vec3):
    c = Capsule()
    c.a = x
    c.b = x
    c.radius = 0.0
    return c


@wp.func
def capsule_wall_gap(c: Capsule, dom: ContactDomain):
    gap = float(BIG)
    for k in range(3):
        if dom.periodic[k] == 0:
            low = wp.min(c.a[k], c.b[k])
            high = wp.max(c.a[k], c.b[k])
            gap = wp.min(gap, wp.min(low, dom.size[k] - high) - c.radius)
    return gap


@wp.kernel(enable_backward=False)
def flag_touching(
    body_pos: wp.array(dtype=wp.vec3),
    body_quat: wp.array(dtype=wp.quat),
    half_length: wp.array(dtype=float),
    radius: wp.array(dtype=float),
    obstacle: Capsule,
    n_capsules: int,
    dom: ContactDomain,
    neighbours: wp.array2d(dtype=wp.int32),
    neighbour_count: wp.array(dtype=wp.int32),
    near_wall: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
):
    """One capsule pair (i, j) a thread (bodies, then the obstacle if n_capsules = n + 1): within
    reach, each goes on the other's neighbour list (zero the counts first); the list keeps
    MAX_NEIGHBOURS, the count goes on. Thread (i, i) flags whether body i is near a wall."""
    i, j = wp.tid()
    if j < i:  # the pair is thread (j, i)'s
        return
    n = half_length.shape[0]
    ci = body_capsule(i, body_pos, body_quat, half_length, radius, obstacle)
    if j == i:
        if i < n:
            wall = wp.where(capsule_wall_gap(ci, dom) < dom.reach, 1, 0)
            near_wall[i] = wall
            if wall != 0:
                wp.atomic_add(counts, NEAR_WALL, 1)
        return
    if capsule_gap(ci, body_capsule(j, body_pos, body_quat, half_length, radius, obstacle), dom) < dom.reach:
        for k in range(2):
            a = wp.where(k == 0, i, j)
            slot = wp.atomic_add(neighbour_count, a, 1)
            if slot < MAX_NEIGHBOURS:
                neighbours[a, slot] = wp.where(k == 0, j, i)
            if slot == 0:
                wp.atomic_add(counts, wp.where(a < n, NEAR_BODY, NEAR_OBSTACLE), 1)


@wp.kernel(enable_backward=False)
def flag_bodies(neighbour_count: wp.array(dtype=wp.int32), near_wall: wp.array(dtype=wp.int32),
                near: wp.array(dtype=wp.int32)):  # fmt: skip
    """near[b] = 1 for a body with a neighbour capsule or a wall within reach."""
    b = wp.tid()
    near[b] = wp.where(neighbour_count[b] > 0 or near_wall[b] != 0, 1, 0)


@wp.kernel(enable_backward=False)
def select_markers(
    m: SurfaceMarkers,
    neighbours: wp.array2d(dtype=wp.int32),
    neighbour_count: wp.array(dtype=wp.int32),
    body_pos: wp.array(dtype=wp.vec3),
    body_quat: wp.array(dtype=wp.quat),
    half_length: wp.array(dtype=float),
    radius: wp.array(dtype=float),
    obstacle: Capsule,
    dom: ContactDomain,
    n_selected: wp.array(dtype=wp.int32),
    selected: wp.array(dtype=wp.int32),
    points: wp.array(dtype=wp.vec3),
):
    """Markers whose true-surface point lies within reach of a neighbour's capsule: only these
    can be in a pair (a partner's point lies inside its own capsule). Appends their indices and
    points (wrapped into the domain) in arbitrary order; a body with more than MAX_NEIGHBOURS
    neighbours keeps all its markers."""
    i = wp.tid()
    b = m.body[i]
    count = neighbour_count[b]
    if count == 0:
        return
    x = surface_point(m, i)
    near = count > MAX_NEIGHBOURS
    k = int(0)
    while k < count and not near:
        cj = body_capsule(neighbours[b, k], body_pos, body_quat, half_length, radius, obstacle)
        if capsule_gap(point_capsule(x), cj, dom) < dom.reach:
            near = True
        k += 1
    if near:
        slot = wp.atomic_add(n_selected, 0, 1)
        selected[slot] = i
        points[slot] = wrap_into_domain(x, dom)


@wp.func
def record_pair(pair: wp.vec2i, pairs: wp.array(dtype=wp.vec2i), pair_count: wp.array(dtype=wp.int32)):
    """Append a pair; past the capacity only the count grows, so the host sees the overflow."""
    slot = wp.atomic_add(pair_count, 0, 1)
    if slot < pairs.shape[0]:
        pairs[slot] = pair


@wp.kernel(enable_backward=False)
def find_pairs(
    grid: wp.uint64,
    grid_points: wp.array(dtype=wp.vec3),
    grid_markers: wp.array(dtype=wp.int32),
    grid_body: wp.array(dtype=wp.int32),
    query_points: wp.array(dtype=wp.vec3),
    query_markers: wp.array(dtype=wp.int32),
    query_body: wp.array(dtype=wp.int32),
    from_obstacle: int,
    dom: ContactDomain,
    pairs: wp.array(dtype=wp.vec2i),
    pair_count: wp.array(dtype=wp.int32),
):
    """One selected query point a thread: selected grid points of other bodies within reach
    (nearest image). grid_/query_markers map the selected points to marker indices.

    Particle queries are the grid's own points, so each pair is recorded once, by the lower point.
    """
    q = wp.tid()
    bq = query_body[query_markers[q]]
    x = query_points[q]
    lo = wp.vec3i(0, 0, 0)
    hi = wp.vec3i(0, 0, 0)
    for k in range(3):  # points are wrapped, so images are only needed near periodic faces
        if dom.periodic[k] != 0:
            if x[k] < dom.reach:
                hi[k] = 1
            if x[k] > dom.size[k] - dom.reach:
                lo[k] = -1
    reach2 = dom.reach * dom.reach
    for sz in range(lo[2], hi[2] + 1):
        for sy in range(lo[1], hi[1] + 1):
            for sx in range(lo[0], hi[0] + 1):
                xq = x + wp.cw_mul(wp.vec3(float(sx), float(sy), float(sz)), dom.size)
                query = wp.hash_grid_query(grid, xq, dom.reach)
                j = int(0)
                while wp.hash_grid_query_next(query, j):
                    mj = grid_markers[j]
                    if grid_body[mj] != bq and wp.length_sq(grid_points[j] - xq) < reach2:
                        if from_obstacle != 0:
                            record_pair(wp.vec2i(mj, -1 - query_markers[q]), pairs, pair_count)
                        elif q < j:
                            record_pair(wp.vec2i(query_markers[q], mj), pairs, pair_count)


@wp.func
def add_load(m: SurfaceMarkers, i: int, lever: wp.vec3, f: wp.vec3):
    fixed_point.add_vec3(m.force, i, f)
    fixed_point.add_vec3(m.torque, i, wp.cross(lever, f))


@wp.func
def reduce_stats(active: int, gap: float, closest: float, largest: float, slot: int,
                 counts: wp.array(dtype=wp.int32), extremes: wp.array(dtype=float), t: int):  # fmt: skip
    """Block sums/extremes of the contact diagnostics; one atomic each per block."""
    n = wp.tile_sum(wp.tile(active))
    g = wp.tile_min(wp.tile(gap))
    c = wp.tile_min(wp.tile(closest))
    f = wp.tile_max(wp.tile(largest))
    if t == 0 and n[0] > 0:
        wp.atomic_add(counts, slot, n[0])
        wp.atomic_min(extremes, SMALLEST_GAP, g[0])
        wp.atomic_min(extremes, CLOSEST, c[0])
        wp.atomic_max(extremes, LARGEST_FORCE, f[0])


@wp.kernel(enable_backward=False)
def pair_forces(
    pairs: wp.array(dtype=wp.vec2i),
    n_pairs: int,
    chunk: int,
    particles: SurfaceMarkers,
    obstacle: SurfaceMarkers,
    body_pos: wp.array(dtype=wp.vec3),
    obstacle_centre: wp.vec3,
    law: ContactLaw,
    dom: ContactDomain,
    counts: wp.array(dtype=wp.int32),
    extremes: wp.array(dtype=float),
):
    """Equal and opposite Table 2 forces at each pair's midpoint; a block takes `chunk` pairs."""
    block, t = wp.tid()
    active = int(0)
    gap = float(BIG)
    closest = float(BIG)
    largest = float(0.0)
    p = block * chunk + t
    end = wp.min((block + 1) * chunk, n_pairs)
    while p < end:
        i = pairs[p][0]
        j = pairs[p][1]
        xi = surface_point(particles, i)
        xj = wp.vec3()
        nj = wp.vec3()
        uj = wp.vec3()
        cj = wp.vec3()
        if j >= 0:
            xj = surface_point(particles, j)
            nj = particles.normal[j]
            uj = particles.velocity[j]
            cj = body_pos[particles.body[j]]
        else:
            xj = surface_point(obstacle, -1 - j)
            nj = obstacle.normal[-1 - j]
            uj = obstacle.velocity[-1 - j]
            cj = obstacle_centre
        d = nearest_image(xj - xi, dom)
        f, delta, on = table2_force(d, particles.normal[i], nj, uj - particles.velocity[i], law)
        if on != 0:
            add_load(particles, i, xi + 0.5 * d - body_pos[particles.body[i]], f)
            if j >= 0:
                add_load(particles, j, xj - 0.5 * d - cj, -f)
            else:
                add_load(obstacle, -1 - j, xj - 0.5 * d - cj, -f)
            active += 1
            gap = wp.min(gap, delta)
            closest = wp.min(closest, wp.length(d))
            largest = wp.max(largest, wp.length(f))
        p += wp.block_dim()
    reduce_stats(active, gap, closest, largest, ACTIVE_PAIRS, counts, extremes, t)


@wp.kernel(enable_backward=False)
def wall_forces(
    chunk: int,
    particles: SurfaceMarkers,
    near_wall: wp.array(dtype=wp.int32),
    body_pos: wp.array(dtype=wp.vec3),
    wall_velocity: wp.array(dtype=wp.vec3),
    law: ContactLaw,
    dom: ContactDomain,
    counts: wp.array(dtype=wp.int32),
    extremes: wp.array(dtype=float),
):
    """Table 2 forces on each marker from the wall faces (x-, x+, y-, y+, z-, z+) within reach; a
    block takes `chunk` markers."""
    block, t = wp.tid()
    active = int(0)
    gap = float(BIG)
    largest = float(0.0)
    i = block * chunk + t
    end = wp.min((block + 1) * chunk, particles.position.shape[0])
    while i < end:
        b = particles.body[i]
        if near_wall[b] != 0:
            x = surface_point(particles, i)
            n_i = particles.normal[i]
            u_i = particles.velocity[i]
            c = body_pos[b]
            for face in range(6):
                k = face // 2
                if dom.periodic[k] == 0:
                    inward = wp.vec3()
                    inward[k] = wp.where(face % 2 == 0, 1.0, -1.0)
                    height = wp.where(face % 2 == 0, x[k], dom.size[k] - x[k])
                    if wp.abs(height) < dom.reach:
                        d = -height * inward
                        f, delta, on = table2_force(d, n_i, inward, wall_velocity[face] - u_i, law)
                        if on != 0:
                            add_load(particles, i, x + 0.5 * d - c, f)
                            active += 1
                            gap = wp.min(gap, delta)
                            largest = wp.max(largest, wp.length(f))
        i += wp.block_dim()
    reduce_stats(active, gap, gap, largest, WALL_CONTACTS, counts, extremes, t)  # to a wall, delta is the distance


@wp.kernel(enable_backward=False)
def range_loads(
    start: wp.array(dtype=wp.int32),
    force: wp.array2d(dtype=wp.int64),
    torque: wp.array2d(dtype=wp.int64),
    range_force: wp.array(dtype=wp.vec3),
    range_torque: wp.array(dtype=wp.vec3),
):
    """Contact force and torque summed over each contiguous marker range: one block a range."""
    r, t = wp.tid()
    f = wp.vec3()
    tq = wp.vec3()
    m = start[r] + t
    while m < start[r + 1]:
        f += fixed_point.read_vec3(force, m)
        tq += fixed_point.read_vec3(torque, m)
        m += wp.block_dim()
    fs = wp.tile_sum(wp.tile(f, preserve_type=True))
    ts = wp.tile_sum(wp.tile(tq, preserve_type=True))
    if t == 0:
        range_force[r] = fs[0]
        range_torque[r] = ts[0]
