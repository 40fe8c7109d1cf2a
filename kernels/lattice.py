"""D3Q19 lattice tables and the fused pull stream–collide kernels (device code only).

Populations are stored shifted, g_q = f_q - w_q, in an array of shape (19, nz, ny, nx) so
that x is the fastest index (structure of arrays). The shift keeps the stored numbers small,
which preserves round-off in fp32 and makes fp16 storage usable at all.

One module of kernels is generated per (storage dtype, periodic axes, force field, moving walls):
what a scene does not use is left out of the generated code instead of being branched on
per cell. BGK is the TRT kernel with omega_minus = omega_plus, so collision is a run-time
parameter.

Two stream–collide kernels do the same arithmetic and differ only in how they stream:
  stream_collide          each link checks its faces and branches to a neighbour's or its own
                          (bounced) population;
  stream_collide_select   the same checks choose the address, and every link does one load.
Which one a Fluid runs, and at what block size, is measured (warpfib.fluid.STREAMS).
"""

import functools
from types import SimpleNamespace

import numpy as np
import warp as wp

# Rest, six faces, twelve edges. Opposite pairs sit next to each other (1<->2, 3<->4, ...).
C = np.array(
    [
        [0, 0, 0],
        [1, 0, 0],
        [-1, 0, 0],
        [0, 1, 0],
        [0, -1, 0],
        [0, 0, 1],
        [0, 0, -1],
        [1, 1, 0],
        [-1, -1, 0],
        [1, -1, 0],
        [-1, 1, 0],
        [1, 0, 1],
        [-1, 0, -1],
        [1, 0, -1],
        [-1, 0, 1],
        [0, 1, 1],
        [0, -1, -1],
        [0, 1, -1],
        [0, -1, 1],
    ],
    dtype=np.int32,
)
W = np.array([1.0 / 3.0] + [1.0 / 18.0] * 6 + [1.0 / 36.0] * 12)
OPP = np.array([int(np.flatnonzero((C == -c).all(axis=1))[0]) for c in C], dtype=np.int32)
Q = len(C)

CX, CY, CZ = (tuple(int(v) for v in C[:, a]) for a in range(3))
WQ = tuple(float(v) for v in W)
OQ = tuple(int(v) for v in OPP)

# Faces are numbered x-, x+, y-, y+, z-, z+ (0..5), the order of the wall-velocity array.
FACES = ("x-", "x+", "y-", "y+", "z-", "z+")

STORAGE_DTYPES = {"fp32": wp.float32, "fp16": wp.float16}

vec19 = wp.types.vector(length=Q, dtype=wp.float32)


@functools.cache
def make_lattice_fields(storage: str):
    """The struct of the lattice's fields as one kernel argument, one type a storage dtype: the
    shifted populations, the per-cell force field, the uniform body force and the walls'
    velocities (Fluid.fields holds one a population buffer)."""
    sdt = STORAGE_DTYPES[storage]

    @wp.struct
    class LatticeFields:
        populations: wp.array4d(dtype=sdt)
        force: wp.array3d(dtype=wp.vec3)
        body_force: wp.array(dtype=wp.vec3)
        wall_velocity: wp.array(dtype=wp.vec3)

    return LatticeFields


@functools.cache
def make_cell_reduction(storage: str):
    """The struct of a reduction over the lattice's cells, one type a storage dtype: the fields
    it reads, and its tiling: one block reduces chunk_size cells, chunks blocks a column of the
    launch (what a column is, the kernel says)."""

    @wp.struct
    class CellReduction:
        fields: make_lattice_fields(storage)
        chunk_size: int
        chunks: int

    return CellReduction


@functools.cache
def make_lattice_kernels(storage: str, periodic: tuple, force_field: bool, moving_walls: bool):
    """Build the kernels of one lattice variant.

    storage: "fp32" or "fp16"; periodic: three bools (x, y, z), a non-periodic axis has
    halfway bounce-back walls on both faces; force_field: add a per-cell force to the uniform
    body force; moving_walls: add the Ladd momentum term of the per-face wall velocities.
    """
    sdt = STORAGE_DTYPES[storage]
    px, py, pz = (bool(p) for p in periodic)
    name = f"warpfib_lattice_{storage}_p{int(px)}{int(py)}{int(pz)}_f{int(force_field)}_m{int(moving_walls)}"
    wp.get_module(name).options.update({"enable_backward": False, "max_unroll": 64})

    @wp.func
    def wall_density(g: wp.array4d(dtype=sdt), k: int, j: int, i: int):
        """Density of a cell next to a wall, for Ladd's term (1 elsewhere: no wall link there)."""
        rho_w = float(1.0)
        edge = int(0)
        if wp.static(not px):
            edge += wp.where(i == 0 or i == g.shape[3] - 1, 1, 0)
        if wp.static(not py):
            edge += wp.where(j == 0 or j == g.shape[2] - 1, 1, 0)
        if wp.static(not pz):
            edge += wp.where(k == 0 or k == g.shape[1] - 1, 1, 0)
        if edge != 0:
            for q in range(19):
                rho_w += float(g[q, k, j, i])
        return rho_w

    @wp.func
    def pull(
        g: wp.array4d(dtype=sdt),
        wall_velocity: wp.array(dtype=wp.vec3),
        k: int,
        j: int,
        i: int,
    ):
        """Stream: populations arriving at (k, j, i), with bounce-back where a link crosses a wall.

        A moving wall adds Ladd's term 2 w_q rho_w c_q.u_w / c_s^2 with rho_w the density of the
        cell next to it (its populations before streaming: the collision keeps the mass)."""
        nz = g.shape[1]
        ny = g.shape[2]
        nx = g.shape[3]
        out = vec19()
        rho_w = float(1.0)
        if wp.static(moving_walls):
            rho_w = wall_density(g, k, j, i)
        for q in range(19):
            si = i - wp.static(CX[q])
            sj = j - wp.static(CY[q])
            sk = k - wp.static(CZ[q])
            wall = int(-1)
            if wp.static(CX[q] != 0):
                if wp.static(px):
                    if si < 0:
                        si += nx
                    if si >= nx:
                        si -= nx
                elif si < 0 or si >= nx:
                    wall = wp.where(si < 0, 0, 1)
            if wp.static(CY[q] != 0):
                if wp.static(py):
                    if sj < 0:
                        sj += ny
                    if sj >= ny:
                        sj -= ny
                elif sj < 0 or sj >= ny:
                    wall = wp.where(sj < 0, 2, 3)
            if wp.static(CZ[q] != 0):
                if wp.static(pz):
                    if sk < 0:
                        sk += nz
                    if sk >= nz:
                        sk -= nz
                elif sk < 0 or sk >= nz:
                    wall = wp.where(sk < 0, 4, 5)
            if wall < 0:
                out[q] = float(g[q, sk, sj, si])
            else:
                gb = float(g[wp.static(OQ[q]), k, j, i])
                if wp.static(moving_walls):
                    cq = wp.vec3(float(wp.static(CX[q])), float(wp.static(CY[q])), float(wp.static(CZ[q])))
                    gb += 6.0 * wp.static(WQ[q]) * rho_w * wp.dot(cq, wall_velocity[wall])
                out[q] = gb
        return out

    @wp.func
    def pull_select(
        g: wp.array4d(dtype=sdt),
        wall_velocity: wp.array(dtype=wp.vec3),
        k: int,
        j: int,
        i: int,
    ):
        """As pull, with one load a link: a wall link loads the cell's own opposite population."""
        nz = g.shape[1]
        ny = g.shape[2]
        nx = g.shape[3]
        out = vec19()
        rho_w = float(1.0)
        if wp.static(moving_walls):
            rho_w = wall_density(g, k, j, i)
        for q in range(19):
            si = i - wp.static(CX[q])
            sj = j - wp.static(CY[q])
            sk = k - wp.static(CZ[q])
            wall = int(-1)
            if wp.static(CX[q] != 0):
                if wp.static(px):
                    si = wp.where(si < 0, si + nx, wp.where(si >= nx, si - nx, si))
                else:
                    wall = wp.where(si < 0, 0, wp.where(si >= nx, 1, wall))
            if wp.static(CY[q] != 0):
                if wp.static(py):
                    sj = wp.where(sj < 0, sj + ny, wp.where(sj >= ny, sj - ny, sj))
                else:
                    wall = wp.where(sj < 0, 2, wp.where(sj >= ny, 3, wall))
            if wp.static(CZ[q] != 0):
                if wp.static(pz):
                    sk = wp.where(sk < 0, sk + nz, wp.where(sk >= nz, sk - nz, sk))
                else:
                    wall = wp.where(sk < 0, 4, wp.where(sk >= nz, 5, wall))
            bounced = wall >= 0
            v = float(
                g[
                    wp.where(bounced, wp.static(OQ[q]), q),
                    wp.where(bounced, k, sk),
                    wp.where(bounced, j, sj),
                    wp.where(bounced, i, si),
                ]
            )
            if wp.static(moving_walls):
                if bounced:  # the same expression as in pull (the same rounding on every compiler)
                    cq = wp.vec3(float(wp.static(CX[q])), float(wp.static(CY[q])), float(wp.static(CZ[q])))
                    v += 6.0 * wp.static(WQ[q]) * rho_w * wp.dot(cq, wall_velocity[wall])
            out[q] = v
        return out

    @wp.func
    def cell_force(force: wp.array3d(dtype=wp.vec3), body_force: wp.array(dtype=wp.vec3), k: int, j: int, i: int):
        fb = body_force[0]
        if wp.static(force_field):
            fb += force[k, j, i]
        return fb

    @wp.func
    def moments(g: vec19, fc: wp.vec3):
        """Density and velocity of shifted populations; the velocity carries Guo's half force."""
        drho = float(0.0)
        m = wp.vec3()
        for q in range(19):
            drho += g[q]
            m += g[q] * wp.vec3(float(wp.static(CX[q])), float(wp.static(CY[q])), float(wp.static(CZ[q])))
        rho = 1.0 + drho
        return rho, (m + 0.5 * fc) / rho

    Fields = make_lattice_fields(storage)
    Reduction = make_cell_reduction(storage)

    @wp.func
    def collision_moments(fields: Fields, k: int, j: int, i: int):
        """Density and velocity the next collision sees at (k, j, i): the streamed populations
        with the cell's force."""
        pops = pull(fields.populations, fields.wall_velocity, k, j, i)
        return moments(pops, cell_force(fields.force, fields.body_force, k, j, i))

    @wp.func
    def collide_store(
        g: vec19,
        fc: wp.vec3,
        omega_plus: float,
        omega_minus: float,
        g_dst: wp.array4d(dtype=sdt),
        k: int,
        j: int,
        i: int,
    ):
        """TRT collision with Guo forcing of streamed populations g; stores the result."""
        rho, u = moments(g, fc)
        usq = wp.dot(u, u)
        # Non-equilibrium part and Guo source term of every direction.
        neq = vec19()
        src = vec19()
        for q in range(19):
            c = wp.vec3(float(wp.static(CX[q])), float(wp.static(CY[q])), float(wp.static(CZ[q])))
            cu = wp.dot(c, u)
            geq = wp.static(WQ[q]) * (rho - 1.0 + rho * (3.0 * cu + 4.5 * cu * cu - 1.5 * usq))
            neq[q] = g[q] - geq
            src[q] = wp.static(WQ[q]) * (3.0 * wp.dot(c - u, fc) + 9.0 * cu * wp.dot(c, fc))
        # TRT: relax the even and odd parts of each opposite pair with their own rates.
        for q in range(19):
            o = wp.static(OQ[q])
            even = 0.5 * (neq[q] + neq[o])
            odd = 0.5 * (neq[q] - neq[o])
            s_even = 0.5 * (src[q] + src[o])
            s_odd = 0.5 * (src[q] - src[o])
            post = (
                g[q]
                - omega_plus * even
                - omega_minus * odd
                + (1.0 - 0.5 * omega_plus) * s_even
                + (1.0 - 0.5 * omega_minus) * s_odd
            )
            g_dst[q, k, j, i] = sdt(post)

    @wp.kernel(module=name)
    def stream_collide(
        g_src: wp.array4d(dtype=sdt),
        g_dst: wp.array4d(dtype=sdt),
        force: wp.array3d(dtype=wp.vec3),
        body_force: wp.array(dtype=wp.vec3),
        wall_velocity: wp.array(dtype=wp.vec3),
        omega_plus: float,
        omega_minus: float,
    ):
        k, j, i = wp.tid()
        g = pull(g_src, wall_velocity, k, j, i)
        collide_store(g, cell_force(force, body_force, k, j, i), omega_plus, omega_minus, g_dst, k, j, i)

    @wp.kernel(module=name)
    def stream_collide_select(
        g_src: wp.array4d(dtype=sdt),
        g_dst: wp.array4d(dtype=sdt),
        force: wp.array3d(dtype=wp.vec3),
        body_force: wp.array(dtype=wp.vec3),
        wall_velocity: wp.array(dtype=wp.vec3),
        omega_plus: float,
        omega_minus: float,
    ):
        k, j, i = wp.tid()
        g = pull_select(g_src, wall_velocity, k, j, i)
        collide_store(g, cell_force(force, body_force, k, j, i), omega_plus, omega_minus, g_dst, k, j, i)

    @wp.kernel(module=name)
    def macroscopic(
        g_src: wp.array4d(dtype=sdt),
        force: wp.array3d(dtype=wp.vec3),
        body_force: wp.array(dtype=wp.vec3),
        wall_velocity: wp.array(dtype=wp.vec3),
        rho_out: wp.array3d(dtype=wp.float32),
        u_out: wp.array3d(dtype=wp.vec3),
    ):
        """Density and velocity that the next collision will see (streamed populations)."""
        k, j, i = wp.tid()
        g = pull(g_src, wall_velocity, k, j, i)
        rho, u = moments(g, cell_force(force, body_force, k, j, i))
        rho_out[k, j, i] = rho
        u_out[k, j, i] = u

    @wp.func
    def store_equilibrium(g_dst: wp.array4d(dtype=sdt), k: int, j: int, i: int, r: float, v: wp.vec3):
        usq = wp.dot(v, v)
        for q in range(19):
            c = wp.vec3(float(wp.static(CX[q])), float(wp.static(CY[q])), float(wp.static(CZ[q])))
            cu = wp.dot(c, v)
            g_dst[q, k, j, i] = sdt(wp.static(WQ[q]) * (r - 1.0 + r * (3.0 * cu + 4.5 * cu * cu - 1.5 * usq)))

    @wp.kernel(module=name)
    def equilibrium(
        rho: wp.array3d(dtype=wp.float32),
        u: wp.array3d(dtype=wp.vec3),
        g_dst: wp.array4d(dtype=sdt),
    ):
        """Fill shifted populations with the equilibrium of given density and velocity fields."""
        k, j, i = wp.tid()
        store_equilibrium(g_dst, k, j, i, rho[k, j, i], u[k, j, i])

    @wp.kernel(module=name)
    def uniform_equilibrium(rho: float, u: wp.vec3, g_dst: wp.array4d(dtype=sdt)):
        """The equilibrium of one density and velocity everywhere."""
        k, j, i = wp.tid()
        store_equilibrium(g_dst, k, j, i, rho, u)

    return SimpleNamespace(
        stream_collide=stream_collide,
        stream_collide_select=stream_collide_select,
        macroscopic=macroscopic,
        equilibrium=equilibrium,
        uniform_equilibrium=uniform_equilibrium,
        pull=pull,
        moments=moments,
        cell_force=cell_force,
        collision_moments=collision_moments,
        Fields=Fields,
        Reduction=Reduction,
        dtype=sdt,
    )
