"""Contact device code of the search: when to search, and the search itself.

A search lists, within the reach (the force reach plus a skin), every pair of true-surface points
on different bodies; until the next one the forces read those pairs at the points' present
places. That holds every pair within the force reach as long as no pair closed in by more than
the skin since the search, which the schedule ensures: each step bounds how far a point may
have moved by the end of the step (body_motion for rigid bodies, point_motion for deforming
ones) and begin_search searches when two bodies may have closed in by more than the skin, or a
body and the obstacle (its speed bound times the steps since the search).

The search kernels return at once in a step that does not search (flag), so their launches
are fixed and a step can be captured: capsule pairs within reach (find_neighbours), the points
within reach of a neighbour's capsule or a wall, one block a chunk (select_points), into the
cells of the grid (insert_points), and each point's partners into its run of the partner list
(find_partners).

On one slab of a decomposed lattice (ContactDomain.block) a point is OWNED by the slab that owns
its height at the search, until the next search: only owned points get partners and forces, so
each pair's force is counted once over all slabs; the points within reach of the slab's heights
are listed as GHOST points, partners of the owned ones.
"""

import warp as wp

from warpfib.kernels.block import near_height, owns_height
from warpfib.kernels.bodies import Pose
from warpfib.kernels.contact import GHOST, OWNED, vec3l, write_load
from warpfib.kernels.contact_points import (
    NEIGHBOUR_CELLS,
    Capsules,
    CellGrid,
    Chunks,
    ContactDomain,
    Neighbours,
    Pairs,
    Points,
    SurfaceMarkers,
    body_capsule,
    capsule_wall_gap,
    cell_number,
    cell_of,
    chunk_body,
    gap_to_body,
    neighbour_room,
    neighbour_slot,
    next_candidate,
    partner_in_slot,
    point_fiber,
    point_capsule,
    point_surface,
    surface_point,
    wrap_into_domain,
)


@wp.struct
class Search:
    """Device state of the search schedule. flag[0]: 1 while this step searches; steps[0]:
    evaluations since the last search (-1 before the first); motion[0]: the largest distance a
    true-surface point may have moved since the last search by the end of this step; listed:
    points in the grid at this search [0] and the previous one [1]; entries: partner entries
    this search needed [0], the most any search needed since the host last read [1]."""

    flag: wp.array(dtype=wp.int32)
    steps: wp.array(dtype=wp.int32)
    motion: wp.array(dtype=float)
    listed: wp.array(dtype=wp.int32)
    entries: wp.array(dtype=wp.int32)
    skin: float
    obstacle_speed: float


@wp.kernel(enable_backward=False)
def body_motion(
    pose: Pose,
    anchor_pos: wp.array(dtype=wp.vec3),
    anchor_quat: wp.array(dtype=wp.quat),
    extent: wp.array(dtype=float),
    capsule_radius: wp.array(dtype=float),
    search: Search,
):
    """Rigid bodies, one thread each: a bound on how far any true-surface point (at most extent
    from the centre) moved since the search, |dX| + 2 sin(theta/2) extent, plus one step at
    the present speed |V| + |omega| extent (the sub-steps of this step). An empty slot (no
    capsule) has no points."""
    b = wp.tid()
    if capsule_radius[b] < 0.0:
        return
    turn = pose.quat[b] * wp.quat_inverse(anchor_quat[b])
    r = extent[b]
    moved = wp.length(pose.position[b] - anchor_pos[b]) + 2.0 * wp.length(wp.vec3(turn[0], turn[1], turn[2])) * r
    ahead = wp.length(pose.velocity[b]) + wp.length(pose.omega[b]) * r
    wp.atomic_max(search.motion, 0, moved + ahead)


@wp.kernel(enable_backward=False)
def point_motion(chunk: int, m: SurfaceMarkers, anchor: wp.array(dtype=wp.vec3), search: Search):
    """Deforming bodies: each true-surface point's distance from where it was at the search,
    plus one step at its speed; a block takes `chunk` markers."""
    block, lane = wp.tid()
    largest = float(0.0)
    i = block * chunk + lane
    end = wp.min((block + 1) * chunk, m.position.shape[0])
    while i < end:
        largest = wp.max(largest, wp.length(surface_point(m, i) - anchor[i]) + wp.length(m.velocity[i]))
        i += wp.block_dim()
    top = wp.tile_max(wp.tile(largest))
    if lane == 0:
        wp.atomic_max(search.motion, 0, top[0])


@wp.kernel(enable_backward=False)
def begin_search(forced: int, search: Search, nb: Neighbours):
    """One thread: search this step if asked, before the first evaluation, or if a pair may have
    closed in by more than the skin since the last search by the end of this step: two bodies
    by 2 motion, a body and the obstacle by motion + obstacle_speed x steps."""
    steps = search.steps[0]
    moved = search.motion[0]
    search.motion[0] = 0.0
    obstacle = search.obstacle_speed * float(steps + 1)
    if forced != 0 or steps < 0 or 2.0 * moved > search.skin or moved + obstacle > search.skin:
        search.flag[0] = 1
        search.steps[0] = 0
        search.listed[1] = search.listed[0]
        search.listed[0] = 0
        search.entries[0] = 0
        for b in range(nb.count.shape[0]):
            nb.count[b] = 0
    else:
        search.flag[0] = 0
        search.steps[0] = steps + 1


@wp.kernel(enable_backward=False)
def clear_cells(search: Search, grid: CellGrid):
    """Empty the cells the previous search filled (one thread a slot of it)."""
    s = wp.tid()
    if search.flag[0] == 0 or s >= search.listed[1]:
        return
    grid.head[cell_number(grid, cell_of(grid, grid.points[s]))] = -1


@wp.kernel(enable_backward=False)
def find_neighbours(
    caps: Capsules,
    n_capsules: int,
    dom: ContactDomain,
    search: Search,
    nb: Neighbours,
    anchor_pos: wp.array(dtype=wp.vec3),
    anchor_quat: wp.array(dtype=wp.quat),
):
    """One body pair (i, j) a thread (bodies, then the obstacle if n_capsules = n + 1): within
    reach (the obstacle: of its nearest capsule), each goes on the other's neighbour list; the
    list keeps what its row holds (neighbour_room), the count goes on. Thread (i, i) flags
    whether body i is near a wall and notes its pose."""
    i, j = wp.tid()
    n = caps.half_length.shape[0]
    if search.flag[0] == 0 or j < i or i == n:  # the pair is thread (j, i)'s; the obstacle is j's
        return
    ci = body_capsule(i, caps)
    if j == i:
        nb.near_wall[i] = wp.where(capsule_wall_gap(ci, dom) < dom.reach, 1, 0)
        anchor_pos[i] = caps.position[i]
        anchor_quat[i] = caps.quat[i]
        return
    if gap_to_body(ci, j, caps, dom) < dom.reach:
        for k in range(2):
            a = wp.where(k == 0, i, j)
            slot = wp.atomic_add(nb.count, a, 1)
            if slot < neighbour_room(nb, a):
                nb.ids[neighbour_slot(a, slot)] = wp.where(k == 0, j, i)


@wp.func
def near_something(
    x: wp.vec3,
    b: int,
    walls: bool,
    nb: Neighbours,
    count: int,
    caps: Capsules,
    dom: ContactDomain,
):
    """Whether x lies within reach of a wall or of a neighbour's capsule (the obstacle's nearest;
    a partner's point lies inside its body's capsules); a body with more neighbours than its row
    lists (more than MAX_NEIGHBOURS) keeps all points."""
    if count > neighbour_room(nb, b):
        return True
    if walls:
        for k in range(3):
            if dom.periodic[k] == 0 and (x[k] < dom.reach or x[k] > dom.size[k] - dom.reach):
                return True
    for k in range(count):
        if gap_to_body(point_capsule(x), nb.ids[neighbour_slot(b, k)], caps, dom) < dom.reach:
            return True
    return False


@wp.kernel(enable_backward=False)
def select_points(
    pts: Points,
    chunks: Chunks,
    pairs: Pairs,
    caps: Capsules,
    dom: ContactDomain,
    search: Search,
    deforming: int,
    anchor: wp.array(dtype=wp.vec3),
):
    """One block a chunk: clear the loads its points got from the previous search, list the
    points near something (they alone can be in a pair or touch a wall) and near the block's
    heights in the grid's slots in arbitrary order, OWNED or GHOST, flag the chunk and the body;
    deforming: note every particle point in anchor."""
    r, lane = wp.tid()
    if search.flag[0] == 0:
        return
    nb = pairs.neighbours
    grid = pairs.grid
    b = chunk_body(pts, chunks, r)
    count = nb.count[b]
    walls = b < pts.n_bodies and nb.near_wall[b] != 0
    listed = count > 0 or walls
    if lane == 0 and b < pts.n_bodies:
        pairs.near[b] = wp.where(listed, 1, 0)
    if not listed and chunks.active[r] == 0 and deforming == 0:
        return
    some = int(0)
    p = chunks.start[r] + lane
    while p < chunks.start[r + 1]:
        x, _ = point_surface(pts, p)
        if deforming != 0 and p < pts.n_particles:
            anchor[p] = x
        if pairs.active[p] != 0:
            write_load(pts, p, vec3l(), vec3l())
        now = int(0)
        if listed and near_height(dom.block, x[2], dom.reach) and near_something(x, b, walls, nb, count, caps, dom):
            now = wp.where(owns_height(dom.block, x[2]), OWNED, GHOST)
        pairs.active[p] = now
        if now != 0:
            slot = wp.atomic_add(search.listed, 0, 1)
            grid.points[slot] = wrap_into_domain(x, dom)
            grid.ids[slot] = p
            some = 1
        p += wp.block_dim()
    flag = wp.tile_max(wp.tile(some))
    if lane == 0:
        chunks.active[r] = flag[0]


@wp.kernel(enable_backward=False)
def insert_points(search: Search, grid: CellGrid):
    """Put each listed slot at the head of its cell's list."""
    s = wp.tid()
    if search.flag[0] == 0 or s >= search.listed[0]:
        return
    c = cell_number(grid, cell_of(grid, grid.points[s]))
    grid.next[s] = wp.atomic_exch(grid.head, c, s)


@wp.kernel(enable_backward=False)
def find_partners(pts: Points, search: Search, dom: ContactDomain, pairs: Pairs):
    """One listed point a thread: an OWNED point counts its partners (points of other bodies
    within reach at the search), reserves a run of the list and fills it; a run past the list's
    end is not written (start marks it; the count of entries still goes up, so the host sees
    how much is needed)."""
    s = wp.tid()
    if search.flag[0] == 0 or s >= search.listed[0]:
        return
    grid = pairs.grid
    partners = pairs.partners
    p = grid.ids[s]
    if pairs.active[p] != OWNED:
        partners.count[p] = 0
        partners.start[p] = 0
        return
    fiber = point_fiber(pts, p)
    x = grid.points[s]
    home = cell_of(grid, x)
    count = int(0)
    cursor = next_candidate(grid, dom, home, wp.vec2i(-1, -1))
    while cursor[0] < NEIGHBOUR_CELLS:
        if partner_in_slot(pts, grid, dom, fiber, x, cursor[1]) >= 0:
            count += 1
        cursor = next_candidate(grid, dom, home, cursor)
    start = wp.atomic_add(search.entries, 0, count)
    wp.atomic_max(search.entries, 1, start + count)
    partners.count[p] = count
    if start + count > partners.ids.shape[0]:
        partners.start[p] = -1 - s
        return
    partners.start[p] = start
    k = start
    cursor = next_candidate(grid, dom, home, wp.vec2i(-1, -1))
    while cursor[0] < NEIGHBOUR_CELLS:
        j = partner_in_slot(pts, grid, dom, fiber, x, cursor[1])
        if j >= 0:
            partners.ids[k] = j
            k += 1
        cursor = next_candidate(grid, dom, home, cursor)
