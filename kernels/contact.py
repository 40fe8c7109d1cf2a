"""Contact device code of the forces: Table 2 and the deep-overlap backstop, per point and range.

Derksen (2020) Table 2, lattice units, between true-surface points (kernels/contact_points.py).
For points i, j on different bodies with normals n_i, n_j and velocities u_i, u_j:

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
|delta| < delta_d and delta_x < lam), so pairs are searched within it plus a skin: without that
cut a wider search would let rim markers of one body, whose normals tilt apart, read a large
negative delta and push hard. Both forces of a pair act at the midpoint of x*_i and x*_j;
torques are about each body's centre, so a pair adds no net torque.

Deeper than the reach a point has no partner left, so a backstop takes over: a point x*_i that
lies inside a neighbour body B (its true shape, a cylinder or sphere) by a depth p beyond the
reach (plus B's capsule margin, which bending may use up) is pushed out along B's nearest face
by Table 2's spring continued, k (delta0 + p) (delta = -p, one partner straight across, w = 1);
B takes the opposite force at x*_i. A point beyond a wall by more than the reach is pushed back
the same way. Within the reach Table 2 alone acts. The backstop has no lubrication: saturated
over hundreds of deep points it would exceed the explicit body update's stability limit; Table
2's lubrication damps the approach before. A point past the middle of B meets B's far face
first and is pushed on through: the backstop holds overlaps shallower than the radius of the
body entered.

The obstacle (e.g. the impeller) has no shape of its own: its points are pushed out of particles.

Each pair is listed on both sides: a point's partners are a contiguous run of the partner list,
so each point sums its own load (no atomics) in fixed point, the same in any order; the two
sides compute exactly opposite forces (negating d, n^ and du is exact in floating point).
"""

import warp as wp

from warpfib.kernels import fixed_point
from warpfib.kernels.bodies import Pose
from warpfib.kernels.fixed_point import fixed, vec3l
from warpfib.kernels.contact_points import (
    BIG,
    NEIGHBOUR_CELLS,
    Chunks,
    ContactDomain,
    Pairs,
    Points,
    body_centre,
    cell_of,
    chunk_body,
    nearest_image,
    neighbour_room,
    neighbour_slot,
    next_candidate,
    partner_in_slot,
    point_state,
    point_surface,
    point_velocity,
)

PARALLEL = wp.constant(1.0e-4)

# Body shapes the backstop knows (their true surface: diameter and length of the template).
NO_SHAPE = wp.constant(0)
CYLINDER = wp.constant(1)
SPHERE = wp.constant(2)

# What a point is at the last search (Contacts.active): not listed, listed with its partners and
# load (owned), listed as a partner only (a ghost: another slab of the lattice owns its height).
OWNED = wp.constant(1)
GHOST = wp.constant(2)

# Slots of the diagnostic counters (cleared before each force evaluation).
PAIR_ENTRIES = wp.constant(0)  # partner entries with a non-zero force: each pair counts twice
WALL_CONTACTS = wp.constant(1)  # marker-wall contacts with a non-zero force
BACKSTOPS = wp.constant(2)  # points pushed out of a body or back from beyond a wall
COUNTERS = 3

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
class Shapes:
    """Per body slot: the backstop's shape (NO_SHAPE, CYLINDER, SPHERE), true-surface radius and
    half length, the template's capsule radius and the capsule's (the difference is the margin
    for bending; -BIG for an empty slot), segments and first, its segment count and first
    segment row, fiber, the body it was built on (no backstop acts between bodies of one
    fiber); per segment row the range that takes the reactions on it (reaction_range, the row
    first[b] + s of body b's segment s)."""

    kind: wp.array(dtype=wp.int32)
    radius: wp.array(dtype=float)
    half_length: wp.array(dtype=float)
    template_radius: wp.array(dtype=float)
    capsule_radius: wp.array(dtype=float)
    segments: wp.array(dtype=wp.int32)
    first: wp.array(dtype=wp.int32)
    fiber: wp.array(dtype=wp.int32)
    reaction_range: wp.array(dtype=wp.int32)


@wp.struct
class ForceSums:
    """What a force evaluation adds up besides each point's load: per chunk its force and
    torque, per range the backstop reactions it takes (fixed point), and the diagnostics:
    counts (COUNTERS slots), extremes (SMALLEST_GAP, LARGEST_FORCE, CLOSEST)."""

    chunk_force: wp.array2d(dtype=wp.int64)
    chunk_torque: wp.array2d(dtype=wp.int64)
    reaction_force: wp.array2d(dtype=wp.int64)
    reaction_torque: wp.array2d(dtype=wp.int64)
    counts: wp.array(dtype=wp.int32)
    extremes: wp.array(dtype=float)


@wp.struct
class Tally:
    """One point's load (fixed point) and what it contributes to the diagnostics."""

    force: vec3l
    torque: vec3l
    pairs: int
    walls: int
    backstops: int
    gap: float
    closest: float
    largest: float


@wp.func
def depth_inside(shapes: Shapes, b: int, x: wp.vec3, pose: Pose, dom: ContactDomain):
    """How deep x lies inside body b's true shape (<= 0: outside), the outward normal of the
    nearest face, x relative to b's centre (nearest image) and b's segment there."""
    kind = shapes.kind[b]
    if kind == NO_SHAPE:
        return float(0.0), wp.vec3(), wp.vec3(), 0
    y = nearest_image(x - pose.position[b], dom)
    q = pose.quat[b]
    local = wp.quat_rotate_inv(q, y)
    radius = shapes.radius[b]
    if kind == SPHERE:
        r = wp.length(local)
        return radius - r, y / wp.max(r, 1.0e-6), y, 0
    half = shapes.half_length[b]
    rho = wp.sqrt(local[1] * local[1] + local[2] * local[2])
    side = radius - rho
    cap = half - wp.abs(local[0])
    n = shapes.segments[b]
    segment = wp.clamp(int((local[0] / (2.0 * half) + 0.5) * float(n)), 0, n - 1)
    if side < cap:
        outward = wp.vec3(0.0, local[1], local[2]) / wp.max(rho, 1.0e-6)
        return wp.min(side, cap), wp.quat_rotate(q, outward), y, segment
    return wp.min(side, cap), wp.quat_rotate(q, wp.vec3(wp.sign(local[0]), 0.0, 0.0)), y, segment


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
def tally_load(t: Tally, f: wp.vec3, lever: wp.vec3, delta: float, distance: float):
    out = t
    out.force = out.force + fixed(f)
    out.torque = out.torque + fixed(wp.cross(lever, f))
    out.gap = wp.min(out.gap, delta)
    out.closest = wp.min(out.closest, distance)
    out.largest = wp.max(out.largest, wp.length(f))
    return out


@wp.func
def tally_pair(
    t: Tally,
    pts: Points,
    j: int,
    x: wp.vec3,
    n: wp.vec3,
    u: wp.vec3,
    lever: wp.vec3,
    law: ContactLaw,
    dom: ContactDomain,
):
    """Add the Table 2 force on a point (x, n, u; lever: x less its body's centre) from partner j
    (most listed partners lie beyond the force reach: their velocity is not read)."""
    xj, nj = point_surface(pts, j)
    d = nearest_image(xj - x, dom)
    if wp.length_sq(d) >= law.reach * law.reach:
        return t
    f, delta, on = table2_force(d, n, nj, point_velocity(pts, j) - u, law)
    if on == 0:
        return t
    out = tally_load(t, f, lever + 0.5 * d, delta, wp.length(d))
    out.pairs = out.pairs + 1
    return out


@wp.func
def write_load(pts: Points, p: int, force: vec3l, torque: vec3l):
    m = pts.particles
    i = p
    if p >= pts.n_particles:
        m = pts.obstacle
        i = p - pts.n_particles
    if m.force.shape[0] == 0:  # per-marker loads not recorded (Contacts record_loads)
        return
    for c in range(3):
        m.force[i, c] = force[c]
        m.torque[i, c] = torque[c]


@wp.func
def reduce_stats(t: Tally, sums: ForceSums, lane: int):
    """Block sums/extremes of the contact diagnostics; one atomic each per block."""
    pairs = wp.tile_sum(wp.tile(int(t.pairs)))
    walls = wp.tile_sum(wp.tile(int(t.walls)))
    backstops = wp.tile_sum(wp.tile(int(t.backstops)))
    gap = wp.tile_min(wp.tile(float(t.gap)))
    closest = wp.tile_min(wp.tile(float(t.closest)))
    largest = wp.tile_max(wp.tile(float(t.largest)))
    if lane == 0 and pairs[0] + walls[0] + backstops[0] > 0:
        wp.atomic_add(sums.counts, PAIR_ENTRIES, pairs[0])
        wp.atomic_add(sums.counts, WALL_CONTACTS, walls[0])
        wp.atomic_add(sums.counts, BACKSTOPS, backstops[0])
        wp.atomic_min(sums.extremes, SMALLEST_GAP, gap[0])
        wp.atomic_min(sums.extremes, CLOSEST, closest[0])
        wp.atomic_max(sums.extremes, LARGEST_FORCE, largest[0])


@wp.func
def tally_walls(t: Tally, x: wp.vec3, n: wp.vec3, u: wp.vec3, lever: wp.vec3, law: ContactLaw, dom: ContactDomain):
    """Table 2 forces from the wall faces (x-, x+, y-, y+, z-, z+) within reach; past a wall by
    more than the force reach, the backstop pushes the point back."""
    out = t
    for face in range(6):
        k = face // 2
        if dom.periodic[k] == 0:
            inward = wp.vec3()
            inward[k] = wp.where(face % 2 == 0, 1.0, -1.0)
            height = wp.where(face % 2 == 0, x[k], dom.size[k] - x[k])
            d = -height * inward
            if height <= -law.reach:
                out = tally_load(out, law.k * (law.delta0 - height) * inward, lever, height, BIG)
                out.backstops = out.backstops + 1
            elif wp.abs(height) < dom.reach:
                f, delta, on = table2_force(d, n, inward, dom.wall_velocity[face] - u, law)
                if on != 0:
                    out = tally_load(out, f, lever + 0.5 * d, delta, delta)  # to a wall, delta is the distance
                    out.walls = out.walls + 1
    return out


@wp.func
def tally_backstop(
    t: Tally,
    x: wp.vec3,
    lever: wp.vec3,
    other: int,
    shapes: Shapes,
    pose: Pose,
    law: ContactLaw,
    dom: ContactDomain,
    sums: ForceSums,
):
    """The backstop against body `other` (module docstring); its reaction goes to the range of
    the other body's segment at x."""
    depth, outward, y, segment = depth_inside(shapes, other, x, pose, dom)
    if depth <= law.reach + shapes.capsule_radius[other] - shapes.template_radius[other]:
        return t
    f = law.k * (law.delta0 + depth) * outward
    r = shapes.reaction_range[shapes.first[other] + segment]
    fixed_point.add_vec3(sums.reaction_force, r, -f)
    fixed_point.add_vec3(sums.reaction_torque, r, wp.cross(y, -f))
    out = tally_load(t, f, lever, -depth, BIG)
    out.backstops = out.backstops + 1
    return out


@wp.func
def merge(stats: Tally, t: Tally):
    out = stats
    out.pairs = out.pairs + t.pairs
    out.walls = out.walls + t.walls
    out.backstops = out.backstops + t.backstops
    out.gap = wp.min(out.gap, t.gap)
    out.closest = wp.min(out.closest, t.closest)
    out.largest = wp.max(out.largest, t.largest)
    return out


@wp.func
def fresh_tally():
    t = Tally()
    t.gap = BIG
    t.closest = BIG
    return t


@wp.kernel(enable_backward=False)
def contact_loads(
    pts: Points,
    chunks: Chunks,
    pairs: Pairs,
    shapes: Shapes,
    pose: Pose,
    law: ContactLaw,
    dom: ContactDomain,
    sums: ForceSums,
):
    """One block a chunk: each OWNED point sums its load from its partners, the walls and the
    backstop against its neighbour bodies, and writes it; the block sums the chunk's force and
    torque in fixed point (the reactions on other bodies go to their ranges' reaction sums)."""
    r, lane = wp.tid()
    if chunks.active[r] == 0:
        if lane == 0:
            for c in range(3):
                sums.chunk_force[r, c] = wp.int64(0)
                sums.chunk_torque[r, c] = wp.int64(0)
        return
    nb = pairs.neighbours
    grid = pairs.grid
    partners = pairs.partners
    b = chunk_body(pts, chunks, r)
    centre = body_centre(pts, pose.position, b)
    walls = b < pts.n_bodies and nb.near_wall[b] != 0
    fiber = pts.n_bodies  # the obstacle's
    if b < pts.n_bodies:
        fiber = shapes.fiber[b]
    n_neighbours = wp.min(nb.count[b], neighbour_room(nb, b))
    stats = fresh_tally()
    f_sum = vec3l()
    t_sum = vec3l()
    p = chunks.start[r] + lane
    while p < chunks.start[r + 1]:
        if pairs.active[p] == OWNED:
            x, n, u = point_state(pts, p)
            lever = x - centre
            t = fresh_tally()
            start = partners.start[p]
            if start >= 0:
                for k in range(start, start + partners.count[p]):
                    t = tally_pair(t, pts, partners.ids[k], x, n, u, lever, law, dom)
            else:  # the run did not fit the list: the same partners from the grid
                xs = grid.points[-1 - start]
                home = cell_of(grid, xs)
                cursor = next_candidate(grid, dom, home, wp.vec2i(-1, -1))
                while cursor[0] < NEIGHBOUR_CELLS:
                    j = partner_in_slot(pts, grid, dom, fiber, xs, cursor[1])
                    if j >= 0:
                        t = tally_pair(t, pts, j, x, n, u, lever, law, dom)
                    cursor = next_candidate(grid, dom, home, cursor)
            if walls:
                t = tally_walls(t, x, n, u, lever, law, dom)
            for k in range(n_neighbours):
                other = nb.ids[neighbour_slot(b, k)]
                if other < pts.n_bodies and shapes.fiber[other] != fiber:
                    t = tally_backstop(t, x, lever, other, shapes, pose, law, dom, sums)
            write_load(pts, p, t.force, t.torque)
            f_sum += t.force
            t_sum += t.torque
            stats = merge(stats, t)
        p += wp.block_dim()
    fs = wp.tile_sum(wp.tile(f_sum, preserve_type=True))
    ts = wp.tile_sum(wp.tile(t_sum, preserve_type=True))
    if lane == 0:
        for c in range(3):
            sums.chunk_force[r, c] = fs[0][c]
            sums.chunk_torque[r, c] = ts[0][c]
    reduce_stats(stats, sums, lane)


@wp.kernel(enable_backward=False)
def sum_ranges(
    first: wp.array(dtype=wp.int32),
    sums: ForceSums,
    range_force: wp.array2d(dtype=wp.int64),
    range_torque: wp.array2d(dtype=wp.int64),
):
    """One thread a range (its chunks first[r] .. first[r + 1] - 1): their fixed-point sums
    plus the backstop reactions it took (then cleared)."""
    r = wp.tid()
    for k in range(3):
        f = sums.reaction_force[r, k]
        t = sums.reaction_torque[r, k]
        for c in range(first[r], first[r + 1]):
            f += sums.chunk_force[c, k]
            t += sums.chunk_torque[c, k]
        range_force[r, k] = f
        range_torque[r, k] = t
        sums.reaction_force[r, k] = wp.int64(0)
        sums.reaction_torque[r, k] = wp.int64(0)
