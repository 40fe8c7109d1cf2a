"""Contact device code shared by the search and the forces: the point set (particle markers,
then the obstacle's), periodic geometry, bounding capsules and the cell grid of a search.

A marker at x with outward unit normal n stands for the point x* = x + r n of the true surface
(r: the immersed-boundary retraction). Points 0..n_particles-1 are the particle markers, the
rest the obstacle's (body index n_bodies). The loads are summed over ranges of points (the
segments of a body, the obstacle); the kernels that visit points take chunks of a range, of at
most CHUNK points, a block each, so that a few large bodies still fill the device.
"""

import warp as wp

from warpfib.kernels.block import BlockGrid

BIG = wp.constant(1.0e30)
MAX_NEIGHBOURS = wp.constant(32)  # bodies listed per body (a body with more keeps all its markers)
NEIGHBOUR_CELLS = wp.constant(27)


@wp.struct
class ContactDomain:
    """Domain size (cells), periodic axes (1/0), the pair search reach (force reach + skin), the
    lattice block whose heights the contacts own (the whole grid in one process) and the walls'
    velocities (per face x-, x+, y-, y+, z-, z+)."""

    size: wp.vec3
    periodic: wp.vec3i
    reach: float
    block: BlockGrid
    wall_velocity: wp.array(dtype=wp.vec3)


@wp.struct
class Capsule:
    """Axis segment a-b and radius: a body's true surface lies inside."""

    a: wp.vec3
    b: wp.vec3
    radius: float


@wp.struct
class Capsules:
    """Bounding capsules: per body its pose, half length and radius along body x (a segment of
    the axis, swept by the radius, enclosing its true surface); then the obstacle's (body n),
    world frame, whose union encloses its true surface (empty without an obstacle)."""

    position: wp.array(dtype=wp.vec3)
    quat: wp.array(dtype=wp.quat)
    half_length: wp.array(dtype=float)
    radius: wp.array(dtype=float)
    obstacle: wp.array(dtype=Capsule)


@wp.struct
class Neighbours:
    """What the last search's capsule pre-check found: per body (then the obstacle, b = n) the
    bodies within reach, count[b] of them, the first neighbour_room(b) listed in ids from
    neighbour_slot(b, 0); and per body whether a wall is. A body's row holds MAX_NEIGHBOURS, the
    obstacle's every body: it may be near many, and its points are many."""

    ids: wp.array(dtype=wp.int32)
    count: wp.array(dtype=wp.int32)
    near_wall: wp.array(dtype=wp.int32)


@wp.func
def neighbour_room(nb: Neighbours, b: int):
    """How many neighbours body b's row lists: MAX_NEIGHBOURS, the obstacle's (b = n) n."""
    n = nb.near_wall.shape[0]
    if b < n:
        return MAX_NEIGHBOURS
    return n


@wp.func
def neighbour_slot(b: int, k: int):
    """Where body b's k-th neighbour is in Neighbours.ids (the obstacle's row follows the bodies')."""
    return b * MAX_NEIGHBOURS + k


@wp.struct
class SurfaceMarkers:
    """World-frame markers of one set (particles or obstacle) and the contact loads on them
    (fixed point, kernels/fixed_point.py: a marker's pairs add up the same on every run); per
    marker its body and its fiber, the body it was built on: no pair joins markers of one fiber
    (the fragments of a broken fiber meet along their break, not in a contact)."""

    position: wp.array(dtype=wp.vec3)
    normal: wp.array(dtype=wp.vec3)
    velocity: wp.array(dtype=wp.vec3)
    body: wp.array(dtype=wp.int32)
    fiber: wp.array(dtype=wp.int32)
    retraction: float
    force: wp.array2d(dtype=wp.int64)
    torque: wp.array2d(dtype=wp.int64)


@wp.struct
class Points:
    """Particle markers (points 0..n_particles-1) and obstacle markers (the rest, body n_bodies)."""

    particles: SurfaceMarkers
    obstacle: SurfaceMarkers
    n_particles: int
    n_bodies: int
    obstacle_centre: wp.vec3


@wp.struct
class CellGrid:
    """Points of a search in cells of at least the reach: per cell a linked list of slots
    (head -1: empty), each slot a point id and its true-surface point at the search (wrapped)."""

    dims: wp.vec3i
    width: wp.vec3
    head: wp.array(dtype=wp.int32)
    next: wp.array(dtype=wp.int32)
    points: wp.array(dtype=wp.vec3)
    ids: wp.array(dtype=wp.int32)


@wp.struct
class PartnerList:
    """Per point the run start[p], count[p] of its partners in ids; start < 0: the run did not
    fit, the partners are found in the grid from slot -1 - start."""

    start: wp.array(dtype=wp.int32)
    count: wp.array(dtype=wp.int32)
    ids: wp.array(dtype=wp.int32)


@wp.struct
class Pairs:
    """What a search lists for the forces until the next one: the bodies' neighbours, the
    listed points in the cell grid, per point whether it is listed (active: 0, OWNED or GHOST,
    kernels/contact.py) and its run of partners, per body whether anything is near it."""

    neighbours: Neighbours
    grid: CellGrid
    active: wp.array(dtype=wp.int32)
    partners: PartnerList
    near: wp.array(dtype=wp.int32)


@wp.struct
class Chunks:
    """Contiguous pieces of the point ranges, each within one body (`chunk_body`): start
    (n + 1), and whether any point of it was listed at the last search."""

    start: wp.array(dtype=wp.int32)
    active: wp.array(dtype=wp.int32)


# ---------------------------------------------------------------------------------------------
# Geometry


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
def point_body(pts: Points, p: int):
    if p < pts.n_particles:
        return pts.particles.body[p]
    return pts.n_bodies


@wp.func
def point_fiber(pts: Points, p: int):
    """The body point p was built on (`SurfaceMarkers`); the obstacle's: n_bodies."""
    if p < pts.n_particles:
        return pts.particles.fiber[p]
    return pts.n_bodies


@wp.func
def point_surface(pts: Points, p: int):
    """True-surface point and normal of point p."""
    if p < pts.n_particles:
        return surface_point(pts.particles, p), pts.particles.normal[p]
    k = p - pts.n_particles
    return surface_point(pts.obstacle, k), pts.obstacle.normal[k]


@wp.func
def point_velocity(pts: Points, p: int):
    if p < pts.n_particles:
        return pts.particles.velocity[p]
    return pts.obstacle.velocity[p - pts.n_particles]


@wp.func
def point_state(pts: Points, p: int):
    """True-surface point, normal and velocity of point p."""
    x, n = point_surface(pts, p)
    return x, n, point_velocity(pts, p)


@wp.func
def chunk_body(pts: Points, chunks: Chunks, r: int):
    """The body that holds chunk r now: that of its first point (a break moves a chunk's
    markers to another body together, as their range lies within one segment)."""
    return point_body(pts, chunks.start[r])


@wp.func
def body_centre(pts: Points, body_pos: wp.array(dtype=wp.vec3), b: int):
    if b < pts.n_bodies:
        return body_pos[b]
    return pts.obstacle_centre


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
def body_capsule(b: int, caps: Capsules):
    """Capsule of body b < n along its body x axis."""
    axis = wp.quat_rotate(caps.quat[b], wp.vec3(caps.half_length[b], 0.0, 0.0))
    c = Capsule()
    c.a = caps.position[b] - axis
    c.b = caps.position[b] + axis
    c.radius = caps.radius[b]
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
def gap_to_body(c: Capsule, b: int, caps: Capsules, dom: ContactDomain):
    """Smallest gap between capsule c and those of body b: its own, or for b = n the nearest of
    the obstacle's."""
    if b < caps.half_length.shape[0]:
        return capsule_gap(c, body_capsule(b, caps), dom)
    gap = float(BIG)
    for k in range(caps.obstacle.shape[0]):
        gap = wp.min(gap, capsule_gap(c, caps.obstacle[k], dom))
    return gap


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


# ---------------------------------------------------------------------------------------------
# The cell grid


@wp.func
def cell_of(grid: CellGrid, x: wp.vec3):
    """Cell of a point (wrapped on periodic axes; beyond a wall: the cell at the wall)."""
    c = wp.vec3i()
    for k in range(3):
        c[k] = wp.clamp(int(wp.floor(x[k] / grid.width[k])), 0, grid.dims[k] - 1)
    return c


@wp.func
def cell_number(grid: CellGrid, c: wp.vec3i):
    return (c[2] * grid.dims[1] + c[1]) * grid.dims[0] + c[0]


@wp.func
def neighbour_cell(grid: CellGrid, dom: ContactDomain, home: wp.vec3i, k: int):
    """Number of the k-th (0..26) cell around home, -1 past a wall or where it would repeat a
    cell (a periodic axis of fewer than three cells)."""
    c = wp.vec3i()
    offset = wp.vec3i(k % 3, (k // 3) % 3, k // 9)
    for a in range(3):
        n = grid.dims[a]
        if dom.periodic[a] != 0 and n < 3:
            if offset[a] >= n:
                return -1
            c[a] = offset[a]
        else:
            c[a] = home[a] + offset[a] - 1
            if dom.periodic[a] != 0:
                c[a] = (c[a] + n) % n
            elif c[a] < 0 or c[a] >= n:
                return -1
    return cell_number(grid, c)


@wp.func
def next_candidate(grid: CellGrid, dom: ContactDomain, home: wp.vec3i, cursor: wp.vec2i):
    """The slot after cursor = (cell k, slot) among the cells around home; start from (-1, -1),
    stop when k reaches NEIGHBOUR_CELLS."""
    k = cursor[0]
    s = cursor[1]
    if s >= 0:
        s = grid.next[s]
    while s < 0 and k < NEIGHBOUR_CELLS:
        k += 1
        if k < NEIGHBOUR_CELLS:
            c = neighbour_cell(grid, dom, home, k)
            if c >= 0:
                s = grid.head[c]
    return wp.vec2i(k, s)


@wp.func
def partner_in_slot(pts: Points, grid: CellGrid, dom: ContactDomain, fiber: int, x: wp.vec3, s: int):
    """The point in slot s if it is on another fiber and was within reach of x at the search, else -1."""
    j = grid.ids[s]
    if point_fiber(pts, j) != fiber and wp.length_sq(nearest_image(grid.points[s] - x, dom)) < dom.reach * dom.reach:
        return j
    return -1
