"""Immersed-boundary device code: interpolation, direct forcing, spreading, per-segment sums.

Markers carry a world position X_m, a target (surface) velocity U_m and a weight
dV_m = A_m * 1 (marker area times one lattice spacing). One forcing iteration is

    u_m   = I[u*](X_m) + I[f](X_m) / 2         (trilinear interpolation I, fluid density ~ 1)
    dF_m  = 2 (U_m - u_m)                      (force density that makes u_m = U_m under Guo)
    f(x) += sum_m dF_m dV_m w(x - X_m)         (spreading with the same trilinear weights w)

where u* is the velocity of the streamed populations without the immersed-boundary force
and f the force field the next stream–collide adds. The force on a body is
-sum_m F_m dV_m over its markers (F_m the sum of its dF_m over iterations). The spreading adds
into a fixed-point copy of f (kernels/fixed_point.py), so a node's sum over its ~10 markers does
not depend on their order.

Work per node, not per marker corner: the markers stamp their stencil nodes with the step's
number (plain writes: all write the same value), then passes over the grid do each node's
share once — clear last step's and this step's nodes, compute u* at this step's (19
populations pulled once, where ~10 markers share a node), and write the fixed-point sums into
f after each spreading pass. A grid pass reads 4 B a cell where it has nothing to do.

Node (i, j, k) sits at (i + 1/2, j + 1/2, k + 1/2). Stencil nodes beyond a periodic face wrap;
beyond a wall they are dropped (a body that close to a wall is the contact model's business).
"""

import functools

import warp as wp

from warpfib.kernels import fixed_point
from warpfib.kernels.lattice import make_lattice_kernels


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
def corner_node(base: wp.vec3i, c: int, dims: wp.vec3i, periodic: wp.vec3i):
    """Grid node (i, j, k) of stencil corner c, with i = -1 if it lies beyond a wall."""
    i = wrap(base[0] + (c & 1), dims[0], periodic[0])
    j = wrap(base[1] + ((c >> 1) & 1), dims[1], periodic[1])
    k = wrap(base[2] + ((c >> 2) & 1), dims[2], periodic[2])
    if i < 0 or j < 0 or k < 0:
        i = -1
    return wp.vec3i(i, j, k)


@wp.func
def node_index(n: wp.vec3i, dims: wp.vec3i):
    """Row of node (i, j, k) in a (cells, 3) fixed-point field, x fastest as in the lattice."""
    return (n[2] * dims[1] + n[1]) * dims[0] + n[0]


@wp.func
def interpolate_field(field: wp.array3d(dtype=wp.vec3), x: wp.vec3, dims: wp.vec3i, periodic: wp.vec3i):
    base, frac = stencil_base(x)
    acc = wp.vec3()
    for c in range(8):
        n = corner_node(base, c, dims, periodic)
        if n[0] >= 0:
            acc += corner_weight(frac, c) * field[n[2], n[1], n[0]]
    return acc


@wp.kernel(enable_backward=False)
def mark_stencils(pos: wp.array(dtype=wp.vec3), dims: wp.vec3i, periodic: wp.vec3i, stamp: int,
                  node_stamp: wp.array3d(dtype=int)):  # fmt: skip
    """Stamp each marker's stencil nodes with this step's number."""
    m = wp.tid()
    base, frac = stencil_base(pos[m])
    for c in range(8):
        n = corner_node(base, c, dims, periodic)
        if n[0] >= 0:
            node_stamp[n[2], n[1], n[0]] = stamp


@wp.kernel(enable_backward=False)
def settle_nodes(
    node_stamp: wp.array3d(dtype=int),
    stamp: int,
    acc: wp.array2d(dtype=wp.int64),
    field: wp.array3d(dtype=wp.vec3),
):
    """Write the fixed-point sums into the force field at this step's stencil nodes."""
    k, j, i = wp.tid()
    if node_stamp[k, j, i] == stamp:
        field[k, j, i] = fixed_point.read_vec3(acc, node_index(wp.vec3i(i, j, k), wp.vec3i(field.shape[2], field.shape[1], field.shape[0])))


@wp.kernel(enable_backward=False)
def forcing_correction(
    pos: wp.array(dtype=wp.vec3),
    target: wp.array(dtype=wp.vec3),
    node_u: wp.array3d(dtype=wp.vec3),
    field: wp.array3d(dtype=wp.vec3),
    dims: wp.vec3i,
    periodic: wp.vec3i,
    first: int,
    d_force: wp.array(dtype=wp.vec3),
    marker_force: wp.array(dtype=wp.vec3),
):
    """dF_m = 2 (U_m - u_m) for one iteration; accumulates F_m."""
    m = wp.tid()
    x = pos[m]
    u = interpolate_field(node_u, x, dims, periodic)
    if first == 0:
        u += 0.5 * interpolate_field(field, x, dims, periodic)
    df = 2.0 * (target[m] - u)
    d_force[m] = df
    if first != 0:
        marker_force[m] = df
    else:
        marker_force[m] = marker_force[m] + df


@wp.kernel(enable_backward=False)
def spread(
    pos: wp.array(dtype=wp.vec3),
    d_force: wp.array(dtype=wp.vec3),
    weight: wp.array(dtype=float),
    dims: wp.vec3i,
    periodic: wp.vec3i,
    acc: wp.array2d(dtype=wp.int64),
):
    m = wp.tid()
    base, frac = stencil_base(pos[m])
    f = d_force[m] * weight[m]
    for c in range(8):
        n = corner_node(base, c, dims, periodic)
        if n[0] >= 0:
            fixed_point.add_vec3(acc, node_index(n, dims), corner_weight(frac, c) * f)


@wp.kernel(enable_backward=False)
def segment_loads(
    segment_start: wp.array(dtype=int),
    segment_body: wp.array(dtype=int),
    pos: wp.array(dtype=wp.vec3),
    marker_force: wp.array(dtype=wp.vec3),
    weight: wp.array(dtype=float),
    body_pos: wp.array(dtype=wp.vec3),
    seg_force: wp.array(dtype=wp.vec3),
    seg_torque: wp.array(dtype=wp.vec3),
):
    """Force and torque (about the body centre) of the fluid on each segment: one block a segment.

    Markers are sorted by body and by segment, so a block reduces a contiguous range: no atomics.
    """
    s, t = wp.tid()
    c = body_pos[segment_body[s]]
    f = wp.vec3()
    tq = wp.vec3()
    m = segment_start[s] + t
    while m < segment_start[s + 1]:
        fm = -weight[m] * marker_force[m]
        f += fm
        tq += wp.cross(pos[m] - c, fm)
        m += wp.block_dim()
    fs = wp.tile_sum(wp.tile(f, preserve_type=True))
    ts = wp.tile_sum(wp.tile(tq, preserve_type=True))
    if t == 0:
        seg_force[s] = fs[0]
        seg_torque[s] = ts[0]


@wp.func
def solid_fraction(p: wp.vec3, radius: float, half_length: float, sphere: int):
    """Volume fraction of a cell whose centre is at body-frame p: clamp(1/2 - signed distance, 0, 1)."""
    if sphere != 0:
        sdf = wp.length(p) - radius
    else:
        sdf = wp.max(wp.sqrt(p[1] * p[1] + p[2] * p[2]) - radius, wp.abs(p[0]) - half_length)
    return wp.clamp(0.5 - sdf, 0.0, 1.0)


@wp.func
def body_box(centre: wp.vec3, q: wp.quat, radius: float, half_length: float, sphere: int):
    """Lower corner and extent (cells) of a body's axis-aligned bounding box, one cell added
    all round for the solid-fraction ramp."""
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
def make_internal_momentum(storage: str, periodic: tuple, force_field: bool, moving_walls: bool):
    """Kernel of the fluid momentum inside each body (Kempe & Froehlich 2012).

    I_b = sum_cells alpha_c rho_c u_c and J_b = sum_cells alpha_c rho_c (x_c - X_b) x u_c, alpha_c the
    cell's solid fraction and u_c the velocity the collision sees (body and IB forces
    included). The hydrodynamic force on a body is then -sum_m F_m dV_m + d I_b / dt and its
    torque -sum_m (X_m - X_b) x F_m dV_m + d J_b / dt: the fluid inside is not assumed to move
    rigidly, which keeps near-neutrally-buoyant bodies stable.
    One block reduces chunk c of body b's bounding box into partial[b, c] (zero past the box):
    the sum over c, in order, is the body's, with no atomics (the same on every run).
    """
    lat = make_lattice_kernels(storage, periodic, force_field, moving_walls)
    sdt = lat.dtype

    @wp.kernel(enable_backward=False, module="unique", module_options={"max_unroll": 64})
    def internal_momentum(
        g: wp.array4d(dtype=sdt),
        force: wp.array3d(dtype=wp.vec3),
        body_force: wp.array(dtype=wp.vec3),
        wall_velocity: wp.array(dtype=wp.vec3),
        chunk_size: int,
        periodic_axes: wp.vec3i,
        body_pos: wp.array(dtype=wp.vec3),
        body_quat: wp.array(dtype=wp.quat),
        radius: wp.array(dtype=float),
        half_length: wp.array(dtype=float),
        sphere: wp.array(dtype=int),
        linear: wp.array2d(dtype=wp.vec3),
        angular: wp.array2d(dtype=wp.vec3),
    ):
        b, chunk, t = wp.tid()
        centre = body_pos[b]
        q = body_quat[b]
        lo, ext = body_box(centre, q, radius[b], half_length[b], sphere[b])
        ex = ext[0]
        ey = ext[1]
        dims = wp.vec3i(g.shape[3], g.shape[2], g.shape[1])
        li = wp.vec3()
        la = wp.vec3()
        cell = chunk * chunk_size + t
        end = wp.min((chunk + 1) * chunk_size, ex * ey * ext[2])
        while cell < end:
            gi = lo[0] + cell % ex
            gj = lo[1] + (cell // ex) % ey
            gk = lo[2] + cell // (ex * ey)
            r = wp.vec3(float(gi) + 0.5, float(gj) + 0.5, float(gk) + 0.5) - centre
            alpha = solid_fraction(wp.quat_rotate_inv(q, r), radius[b], half_length[b], sphere[b])
            i = wrap(gi, dims[0], periodic_axes[0])
            j = wrap(gj, dims[1], periodic_axes[1])
            k = wrap(gk, dims[2], periodic_axes[2])
            if alpha > 0.0 and i >= 0 and j >= 0 and k >= 0:
                pops = lat.pull(g, wall_velocity, k, j, i)
                rho, u = lat.moments(pops, lat.cell_force(force, body_force, k, j, i))
                li += alpha * rho * u
                la += alpha * rho * wp.cross(r, u)
            cell += wp.block_dim()
        si = wp.tile_sum(wp.tile(li, preserve_type=True))
        sa = wp.tile_sum(wp.tile(la, preserve_type=True))
        if t == 0:
            linear[b, chunk] = si[0]
            angular[b, chunk] = sa[0]

    return internal_momentum


@functools.cache
def make_prepare_nodes(storage: str, periodic: tuple, moving_walls: bool):
    """Grid pass at the start of a step's forcing: clear the force field and its fixed-point
    sums at last step's and this step's stencil nodes, and compute u* (streamed populations,
    body force only) at this step's."""
    lat = make_lattice_kernels(storage, periodic, True, moving_walls)
    sdt = lat.dtype

    @wp.kernel(enable_backward=False, module="unique", module_options={"max_unroll": 64})
    def prepare_nodes(
        g: wp.array4d(dtype=sdt),
        body_force: wp.array(dtype=wp.vec3),
        wall_velocity: wp.array(dtype=wp.vec3),
        node_stamp: wp.array3d(dtype=int),
        stamp: int,
        last_stamp: int,
        node_u: wp.array3d(dtype=wp.vec3),
        field: wp.array3d(dtype=wp.vec3),
        acc: wp.array2d(dtype=wp.int64),
    ):
        k, j, i = wp.tid()
        s = node_stamp[k, j, i]
        if s == stamp or s == last_stamp:
            field[k, j, i] = wp.vec3()
            row = node_index(wp.vec3i(i, j, k), wp.vec3i(field.shape[2], field.shape[1], field.shape[0]))
            for a in range(3):
                acc[row, a] = wp.int64(0)
        if s == stamp:
            rho, u = lat.moments(lat.pull(g, wall_velocity, k, j, i), body_force[0])
            node_u[k, j, i] = u

    return prepare_nodes
