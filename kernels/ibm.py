"""Immersed-boundary device code: node list, interpolation, direct forcing, spreading, loads.

Markers carry a world position X_m, a target (surface) velocity U_m and a weight
dV_m = A_m * 1 (marker area times one lattice spacing). One forcing iteration is

    rho_m = I[rho](X_m),  u_m = I[u*](X_m) + I[f](X_m) / (2 rho_m)   (trilinear interpolation I)
    dF_m  = 2 rho_m (U_m - u_m)              (Guo: the force density that makes u_m = U_m)
    f(x) += sum_m dF_m dV_m w(x - X_m)       (spreading with the same trilinear weights w)

where u* is the velocity of the streamed populations without the immersed-boundary force
and f the force field the next stream–collide adds. The load on a body is minus what its
markers handed the fluid: force -sum_m sum_c w_c F_m dV_m and torque
-sum_m sum_c (x_c - X_b) x w_c F_m dV_m over the stencil nodes x_c each marker spread into
(F_m the sum of its dF_m over iterations, X_b the body centre), so the recorded load is what
the fluid receives, to float32 rounding, also where stencil nodes are dropped.

Work per node, not per marker corner and not per cell: the markers claim their stencil nodes
in a compact list (a per-cell slot map, FREE or the node's slot; slots handed out per block
with one atomic), and the per-node work runs over the list only — clear last step's nodes,
compute u* and rho (19 populations pulled once, where ~10 markers share a node), write the
spread sums into f. The spreading adds into fixed-point sums per node
(kernels/fixed_point.py), so a node's sum does not depend on the order its markers arrive
in, nor on the slot it got: the result is the same on every run.

Node (i, j, k) sits at (i + 1/2, j + 1/2, k + 1/2). Stencil nodes beyond a periodic face wrap
(the torque takes the node's unwrapped position); beyond a wall they are dropped, and with them
their share of the marker's load, which reaches no fluid (an impeller shaft meeting the lid, a
particle resting on the floor).

Loads are fixed-point sums too: each marker's share of its segment's force and torque is
converted to integers before it is added, so a segment's load is the same whatever chunks, in
whatever order, add it up. On one slab of a decomposed lattice (kernels/block.py) the stencil
nodes are those the slab holds, and a marker's load is added by the slab that owns the plane of
its height only: the slabs' integer sums add up to the load of the whole grid exactly.
"""

import functools

import warp as wp

from warpfib.kernels import fixed_point
from warpfib.kernels.block import BlockGrid, local_plane, own_plane, owns_height
from warpfib.kernels.bodies import Pose, Segments
from warpfib.kernels.fiber import Shape
from warpfib.kernels.fixed_point import fixed, vec3l
from warpfib.kernels.lattice import make_lattice_kernels

FREE = wp.constant(-1)  # slot map: the cell is not a stencil node of this step
CLAIMED = wp.constant(-2)  # a marker won the cell, its slot is not written yet (claim_nodes only)

vec8i = wp.types.vector(length=8, dtype=int)


@wp.struct
class Nodes:
    """The step's stencil nodes. Per cell of the block its slot (FREE or its node's); per node,
    `capacity` of them, its cell, (u*, rho) and the fixed-point sums of the force spread into it.
    listed[0]: the nodes claimed (beyond the capacity they are not listed, and the host reports
    it). The kernels take the force field by cell beside it (`field`)."""

    slot: wp.array(dtype=int)
    capacity: int
    cell: wp.array(dtype=int)
    state: wp.array(dtype=wp.vec4)
    acc: wp.array2d(dtype=wp.int64)
    listed: wp.array(dtype=int)


@wp.struct
class MarkerChunks:
    """The markers in chunks of one segment's, a block each: chunk c is markers start[c] ..
    start[c + 1] - 1 of segment[c]; per segment body, the body whose centre its torque is about,
    and the fixed-point sums of its load, force and torque, which the chunks add to; per marker
    its weight dV_m."""

    start: wp.array(dtype=int)
    segment: wp.array(dtype=int)
    body: wp.array(dtype=int)
    weight: wp.array(dtype=float)
    force: wp.array2d(dtype=wp.int64)
    torque: wp.array2d(dtype=wp.int64)


@wp.struct
class Solids:
    """The bodies the fluid momentum is summed inside, and the sums. Per body as built its
    radius, half length and sphere (1) or cylinder (0); segments: bent cylinders' ranges of
    bending segments (their bent shape's rows, kernels/fiber.py Shape), whose rows read those of
    their home. Fixed-point sums (kernels/fixed_point.py): linear[b], angular[b] per body slot
    (about the body centre) and, bent, segment_linear per segment row."""

    radius: wp.array(dtype=float)
    half_length: wp.array(dtype=float)
    sphere: wp.array(dtype=int)
    segments: Segments
    linear: wp.array2d(dtype=wp.int64)
    angular: wp.array2d(dtype=wp.int64)
    segment_linear: wp.array2d(dtype=wp.int64)


@wp.func
def listed_nodes(nodes: Nodes):
    """How many nodes the list holds."""
    return wp.min(nodes.listed[0], nodes.capacity)


@wp.func
def stencil_base(x: wp.vec3):
    """Lower stencil node and trilinear fractions of a point."""
    s = x - wp.vec3(0.5)
    b = wp.vec3i(int(wp.floor(s[0])), int(wp.floor(s[1])), int(wp.floor(s[2])))
    return b, s - wp.vec3(float(b[0]), float(b[1]), float(b[2]))


@wp.func
def wrap(n: int, size: int, periodic: int):
    """Index inside the grid, or -1 for a node beyond a wall."""
    if n >= 0 and n < size:
        return n
    if periodic != 0:
        return (n + size) % size
    return -1


@wp.func
def corner_weight(frac: wp.vec3, c: int):
    """Trilinear weight of stencil corner c = 0..7 (bit 0: x, bit 1: y, bit 2: z)."""
    wx = wp.where((c & 1) != 0, frac[0], 1.0 - frac[0])
    wy = wp.where((c & 2) != 0, frac[1], 1.0 - frac[1])
    wz = wp.where((c & 4) != 0, frac[2], 1.0 - frac[2])
    return wx * wy * wz


@wp.func
def corner_offset(frac: wp.vec3, c: int):
    """Stencil corner c's node less the marker (cells): its bits less the trilinear fractions."""
    return wp.vec3(float(c & 1), float((c >> 1) & 1), float((c >> 2) & 1)) - frac


@wp.func
def corner_cell(base: wp.vec3i, c: int, block: BlockGrid):
    """Local cell index (x fastest, as in the lattice) of stencil corner c, or -1 beyond a wall
    or outside the planes the block holds."""
    dims = block.dims
    i = wrap(base[0] + (c & 1), dims[0], block.periodic[0])
    j = wrap(base[1] + ((c >> 1) & 1), dims[1], block.periodic[1])
    k = wrap(base[2] + ((c >> 2) & 1), dims[2], block.periodic[2])
    if i < 0 or j < 0 or k < 0:
        return -1
    k = local_plane(block, k)
    if k < 0:
        return -1
    return (k * dims[1] + j) * dims[0] + i


@wp.func
def stencil_in_block(base: wp.vec3i, block: BlockGrid):
    """Whether a stencil with lower node `base` has a plane among those the block holds."""
    for dz in range(2):
        k = wrap(base[2] + dz, block.dims[2], block.periodic[2])
        if k >= 0:
            if local_plane(block, k) >= 0:
                return True
    return False


@wp.kernel(enable_backward=False)
def release_nodes(nodes: Nodes, field: wp.array(dtype=wp.vec3), peak: wp.array(dtype=int)):
    """Take last step's nodes out of the slot map and clear their force; keep the largest count."""
    s = wp.tid()
    if s == 0:
        peak[0] = wp.max(peak[0], nodes.listed[0])
    if s < listed_nodes(nodes):
        cell = nodes.cell[s]
        nodes.slot[cell] = FREE
        field[cell] = wp.vec3()


@wp.kernel(enable_backward=False)
def claim_nodes(pos: wp.array(dtype=wp.vec3), block: BlockGrid, nodes: Nodes):
    """Each marker claims the free nodes of its stencil (compare-and-swap on the slot map); the
    block's claims get consecutive slots from one atomic add. A node past the capacity is not
    listed (listed[0] then exceeds it, which the host reports)."""
    b, t = wp.tid()
    m = b * wp.block_dim() + t
    won = vec8i()
    count = int(0)
    if m < pos.shape[0]:
        base, frac = stencil_base(pos[m])
        for c in range(8):
            cell = corner_cell(base, c, block)
            if cell >= 0:
                if nodes.slot[cell] == FREE:
                    if wp.atomic_cas(nodes.slot, cell, FREE, CLAIMED) == FREE:
                        won[count] = cell
                        count += 1
    # Tile operations synchronise the block: every thread takes part, none inside a branch.
    offset = wp.tile_scan_exclusive(wp.tile(count))
    total = wp.tile_extract(wp.tile_sum(wp.tile(count)), 0)
    block_start = int(0)
    if t == 0:
        block_start = wp.atomic_add(nodes.listed, 0, total)
    first = wp.tile_extract(wp.tile_sum(wp.tile(block_start)), 0) + wp.tile_extract(offset, t)
    for c in range(count):
        s = first + c
        if s < nodes.capacity:
            nodes.slot[won[c]] = s
            nodes.cell[s] = won[c]
        else:
            nodes.slot[won[c]] = FREE


@wp.kernel(enable_backward=False)
def force_markers(
    chunks: MarkerChunks,
    pos: wp.array(dtype=wp.vec3),
    target: wp.array(dtype=wp.vec3),
    centre: wp.array(dtype=wp.vec3),
    block: BlockGrid,
    nodes: Nodes,
    field: wp.array(dtype=wp.vec3),
    first: int,
):
    """One forcing iteration over a chunk of one segment's markers (one block a chunk):
    dF_m = 2 rho_m (U_m - u_m), spread into the nodes' fixed-point sums at once, and the
    chunk's load, minus what was spread (sum_c w_c dF_m dV_m over the nodes that took a share,
    torque about the body centre from each node's position), over the markers whose height the
    block owns, added in fixed point to its segment's (a non-finite one is counted instead).
    The owning block holds every stencil node of its markers (its ghost planes included), so
    the nodes that took a share are the whole grid's. centre: per body, the point torques are about."""
    ch, t = wp.tid()
    x_b = centre[chunks.body[chunks.segment[ch]]]
    f = vec3l()
    tq = vec3l()
    bad = int(0)
    m = chunks.start[ch] + t
    while m < chunks.start[ch + 1]:
        x = pos[m]
        base, frac = stencil_base(x)
        owned = owns_height(block, x[2])
        if not (owned or stencil_in_block(base, block)):  # another slab's marker: nothing to do here
            m += wp.block_dim()
            continue
        slots = vec8i()
        u = wp.vec3()
        fi = wp.vec3()
        rho = float(0.0)
        known = float(0.0)  # the weight of the nodes there are
        lever = wp.vec3()  # sum of w_c (x_c - X_m) over them (0 for a whole stencil)
        for c in range(8):
            cell = corner_cell(base, c, block)
            s = int(FREE)
            if cell >= 0:
                s = nodes.slot[cell]
            slots[c] = s
            if s >= 0:
                w = corner_weight(frac, c)
                node = nodes.state[s]
                u += w * wp.vec3(node[0], node[1], node[2])
                rho += w * node[3]
                known += w
                lever += w * corner_offset(frac, c)
                if first == 0:
                    fi += w * field[cell]
        rho_m = wp.where(known > 0.0, rho / known, 1.0)  # nodes beyond a wall carry no density
        df = 2.0 * rho_m * (target[m] - u - 0.5 * fi / rho_m)
        g = chunks.weight[m] * df
        for c in range(8):
            if slots[c] >= 0:
                fixed_point.add_vec3(nodes.acc, slots[c], corner_weight(frac, c) * g)
        if owned:
            if wp.isfinite(g):  # the load: what the nodes took, their share `known` of g
                f -= fixed(known * g)
                tq -= fixed(wp.cross(known * (x - x_b) + lever, g))
            else:
                bad += 1
        m += wp.block_dim()
    fs = wp.tile_sum(wp.tile(f, preserve_type=True))
    ts = wp.tile_sum(wp.tile(tq, preserve_type=True))
    bs = wp.tile_sum(wp.tile(bad))
    if t == 0:
        segment = chunks.segment[ch]
        fixed_point.add_fixed(chunks.force, segment, fs[0])
        fixed_point.add_fixed(chunks.torque, segment, ts[0])
        if bs[0] != 0:
            wp.atomic_add(chunks.force, segment, fixed_point.NONFINITE, wp.int64(bs[0]))


@wp.kernel(enable_backward=False)
def settle_nodes(nodes: Nodes, field: wp.array(dtype=wp.vec3)):
    """Write the nodes' fixed-point sums into the force field."""
    s = wp.tid()
    if s < listed_nodes(nodes):
        field[nodes.cell[s]] = fixed_point.read_vec3(nodes.acc, s)


@wp.kernel(enable_backward=False)
def adopt_ghost_states(nodes: Nodes, block: BlockGrid, planes: wp.array3d(dtype=wp.vec4)):
    """Listed nodes in a ghost plane take (u*, rho) from the neighbour that owns the plane:
    planes[0] below the block's own planes, planes[3] above (kernels' node state of them)."""
    s = wp.tid()
    if s >= listed_nodes(nodes):
        return
    cell = nodes.cell[s]
    nx = block.dims[0]
    ny = block.dims[1]
    k = cell // (nx * ny)
    if own_plane(block, k):
        return
    side = wp.where(k < block.first, 0, 3)
    nodes.state[s] = planes[side, (cell // nx) % ny, cell % nx]


@functools.cache
def make_prepare_nodes(storage: str, periodic: tuple, moving_walls: bool):
    """(prepare_nodes, boundary_states): per listed node, zero its fixed-point sums and store
    (u*, rho) of the streamed populations with the body force only; the same (u*, rho) of every
    cell of a block's first and last own planes, into planes[1] and planes[2] (what the
    neighbours' ghost nodes take, adopt_ghost_states)."""
    lat = make_lattice_kernels(storage, periodic, True, moving_walls)

    @wp.func
    def streamed_state(fields: lat.Fields, k: int, j: int, i: int):
        pops = lat.pull(fields.populations, fields.wall_velocity, k, j, i)
        rho, u = lat.moments(pops, fields.body_force[0])
        return wp.vec4(u[0], u[1], u[2], rho)

    @wp.kernel(enable_backward=False, module="unique", module_options={"max_unroll": 64})
    def prepare_nodes(fields: lat.Fields, nodes: Nodes):
        s = wp.tid()
        if s >= listed_nodes(nodes):
            return
        cell = nodes.cell[s]
        nx = fields.populations.shape[3]
        ny = fields.populations.shape[2]
        nodes.state[s] = streamed_state(fields, cell // (nx * ny), (cell // nx) % ny, cell % nx)
        for a in range(3):
            nodes.acc[s, a] = wp.int64(0)

    @wp.kernel(enable_backward=False, module="unique", module_options={"max_unroll": 64})
    def boundary_states(fields: lat.Fields, block: BlockGrid, planes: wp.array3d(dtype=wp.vec4)):
        side, j, i = wp.tid()
        k = wp.where(side == 0, block.first, block.last - 1)
        planes[1 + side, j, i] = streamed_state(fields, k, j, i)

    return prepare_nodes, boundary_states


@wp.func
def axial_excess(y: wp.vec3, offset: wp.vec3, turn: wp.quat, x_mid: float, half_length: float):
    """How far body-frame point y lies beyond the axial range |x1 - x_mid| <= half_length of a
    segment moved to R p + offset (0 inside the range)."""
    p = wp.quat_rotate_inv(turn, y - offset)
    return wp.max(wp.abs(p[0] - x_mid) - half_length, 0.0)


@wp.func
def body_box(centre: wp.vec3, q: wp.quat, radius: float, half_length: float, sphere: int):
    """Lower corner and extent (cells) of the axis-aligned bounding box of a cylinder (axis
    body x) or sphere, one cell added all round for the solid-fraction ramp."""
    a = wp.quat_rotate(q, wp.vec3(1.0, 0.0, 0.0))
    half = wp.vec3(radius + 1.0)
    if sphere == 0:
        for k in range(3):
            half[k] = wp.abs(a[k]) * half_length + radius * wp.sqrt(wp.max(1.0 - a[k] * a[k], 0.0)) + 1.0
    c = centre - wp.vec3(0.5)
    lo = wp.vec3i(int(wp.floor(c[0] - half[0])), int(wp.floor(c[1] - half[1])), int(wp.floor(c[2] - half[2])))
    hi = wp.vec3i(int(wp.ceil(c[0] + half[0])), int(wp.ceil(c[1] + half[1])), int(wp.ceil(c[2] + half[2])))
    return lo, hi - lo + wp.vec3i(1, 1, 1)


@functools.cache
def make_internal_momentum(storage: str, periodic: tuple, force_field: bool, moving_walls: bool, bent: bool):
    """Kernel of the fluid momentum inside each body (Kempe & Froehlich 2012).

    I_b = sum_cells alpha_c rho_c u_c and J_b = sum_cells alpha_c rho_c (x_c - X_b) x u_c, alpha_c the
    cell's solid fraction clamp(1/2 - signed distance, 0, 1) and u_c the velocity the collision
    sees (body and IB forces included). The hydrodynamic force on a body is then
    -sum_m F_m dV_m + d I_b / dt and its torque -sum_m (X_m - X_b) x F_m dV_m + d J_b / dt: the
    fluid inside is not assumed to move rigidly, which keeps near-neutrally-buoyant bodies stable.

    bent: a body is the union of its segments' cylinder pieces, one a segment row (Solids'
    Segments), each a piece of the template of the body the row was built in (its home: radius
    and half length H, N pieces; piece i = index[row] spans x1 = -H + 2 i H / N ... -H + 2 (i + 1)
    H / N) moved by its segment transform (the Shape's offset and quat, as for the markers). Each
    piece sums over its own bounding box the cells it is the nearest piece to (among itself and
    its neighbours in its body now), so every cell counts once; the body's first and last pieces
    are capped at the template's ends, or at their own segment's end where a break cut the
    template. It adds to the body that holds the row now (segments.body, about that body's
    centre) and its linear momentum to its own row of segment_linear too. Otherwise the body is
    one cylinder (or sphere). One block reduces a chunk of a piece's box (`cells`: chunk_size
    cells a chunk, `chunks` of them a piece; launched over [bodies, chunks], or [segment rows,
    chunks] bent) and adds it to the body's linear[b], angular[b] (Solids): fixed-point sums of
    each cell's share (the same whatever order the blocks add in), over the cells of the block's
    own planes (on one slab of a decomposed lattice, its share of the body); a cell whose momentum
    is not finite is counted in linear's NONFINITE column instead.
    """
    lat = make_lattice_kernels(storage, periodic, force_field, moving_walls)

    @wp.kernel(enable_backward=False, module="unique", module_options={"max_unroll": 64})
    def internal_momentum(
        cells: lat.Reduction,
        block: BlockGrid,
        pose: Pose,
        shape: Shape,
        solids: Solids,
    ):
        unit, chunk, t = wp.tid()  # unit: the body, or bent the segment row (a piece of a body)
        b = unit
        home = unit
        s = int(0)  # the piece's place in its body now
        pieces = int(1)
        index = int(0)  # its place in its home's template
        template_pieces = int(1)
        if wp.static(bent):
            segments = solids.segments
            b = segments.body[unit]
            home = segments.home[unit]
            s = unit - segments.first[b]
            pieces = segments.count[b]
            index = segments.index[unit]
            template_pieces = segments.template_count[home]
        centre = pose.position[b]
        q = pose.quat[b]
        r_b = solids.radius[home]
        half = solids.half_length[home]
        piece_half = half / float(template_pieces)
        x_mid = -half + (2.0 * float(index) + 1.0) * piece_half
        piece_centre = centre
        piece_quat = q
        if wp.static(bent):
            piece_centre = centre + wp.quat_rotate(
                q, shape.offset[unit] + wp.quat_rotate(shape.quat[unit], wp.vec3(x_mid, 0.0, 0.0))
            )
            piece_quat = q * shape.quat[unit]
        lo, ext = body_box(piece_centre, piece_quat, r_b, piece_half, solids.sphere[home])
        ex = ext[0]
        ey = ext[1]
        dims = block.dims
        li = vec3l()
        la = vec3l()
        bad = int(0)
        cell = chunk * cells.chunk_size + t
        end = wp.min((chunk + 1) * cells.chunk_size, ex * ey * ext[2])
        while cell < end:
            gi = lo[0] + cell % ex
            gj = lo[1] + (cell // ex) % ey
            gk = lo[2] + cell // (ex * ey)
            r = wp.vec3(float(gi) + 0.5, float(gj) + 0.5, float(gk) + 0.5) - centre
            y = wp.quat_rotate_inv(q, r)
            if solids.sphere[home] != 0:
                sdf = wp.length(y) - r_b
            elif wp.static(bent):
                # The cylinder about this segment's axis, capped at its body's own ends only; a
                # neighbour segment whose axial range the cell lies closer to owns the cell.
                p = wp.quat_rotate_inv(shape.quat[unit], y - shape.offset[unit])
                sdf = wp.sqrt(p[1] * p[1] + p[2] * p[2]) - r_b
                if s == 0:
                    low = wp.where(index == 0, -half, x_mid - piece_half)
                    sdf = wp.max(sdf, low - p[0])
                if s == pieces - 1:
                    high = wp.where(index == template_pieces - 1, half, x_mid + piece_half)
                    sdf = wp.max(sdf, p[0] - high)
                excess = wp.max(wp.abs(p[0] - x_mid) - piece_half, 0.0)
                for n in range(2):
                    o = s - 1 + 2 * n
                    if sdf < 0.5 and o >= 0 and o < pieces:  # (beyond 0.5 the cell is outside anyway)
                        other = axial_excess(
                            y,
                            shape.offset[unit + o - s],
                            shape.quat[unit + o - s],
                            x_mid + float(o - s) * 2.0 * piece_half,
                            piece_half,
                        )
                        if other < excess or (other == excess and o < s):
                            sdf = 1.0e6
            else:
                sdf = wp.max(wp.sqrt(y[1] * y[1] + y[2] * y[2]) - r_b, wp.abs(y[0]) - half)
            alpha = wp.clamp(0.5 - sdf, 0.0, 1.0)
            i = wrap(gi, dims[0], block.periodic[0])
            j = wrap(gj, dims[1], block.periodic[1])
            k = wrap(gk, dims[2], block.periodic[2])
            if k >= 0:
                k = local_plane(block, k)
            if alpha > 0.0 and i >= 0 and j >= 0 and own_plane(block, k):
                rho, u = lat.collision_moments(cells.fields, k, j, i)
                if wp.isfinite(rho * u):
                    li += fixed(alpha * rho * u)
                    la += fixed(alpha * rho * wp.cross(r, u))
                else:
                    bad += 1
            cell += wp.block_dim()
        si = wp.tile_sum(wp.tile(li, preserve_type=True))
        sa = wp.tile_sum(wp.tile(la, preserve_type=True))
        bs = wp.tile_sum(wp.tile(bad))
        if t == 0:
            fixed_point.add_fixed(solids.linear, b, si[0])
            fixed_point.add_fixed(solids.angular, b, sa[0])
            if bs[0] != 0:
                wp.atomic_add(solids.linear, b, fixed_point.NONFINITE, wp.int64(bs[0]))
            if wp.static(bent):
                fixed_point.add_fixed(solids.segment_linear, unit, si[0])
                if bs[0] != 0:
                    wp.atomic_add(solids.segment_linear, unit, fixed_point.NONFINITE, wp.int64(bs[0]))

    return internal_momentum
