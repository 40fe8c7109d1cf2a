"""Device code of flow-rate control: the fluid's total momentum, reduced on the device.

The momentum of a cell is rho u = sum_q f_q c_q + F/2 of the streamed populations with the
cell's force F (Guo), i.e. the momentum the next collision sees. Its sum over the grid,
divided by the cell count, is the mean mass flux: rho times the superficial velocity Q / A
along a periodic axis (every cross-section carries the same Q in a steady flow).
"""

import functools

import warp as wp

from warpfib.kernels.lattice import make_lattice_kernels


@functools.cache
def make_total_momentum(storage: str, periodic: tuple, force_field: bool, moving_walls: bool):
    """Kernel writing each block's share of sum_cells rho u into partial[chunk].

    Launched tiled over [planes x chunks a plane]: one block reduces `chunk_size` consecutive
    cells (x fastest) of one z plane, planes first .. first + planes - 1; the caller adds the
    partial sums in order, so the total is the same on every run (float atomics would add them
    in whatever order the blocks finish), and a chunk never spans two slabs of a decomposed
    lattice, which therefore add the same partial sums.
    """
    lat = make_lattice_kernels(storage, periodic, force_field, moving_walls)
    sdt = lat.dtype

    @wp.kernel(enable_backward=False, module="unique", module_options={"max_unroll": 64})
    def total_momentum(
        g: wp.array4d(dtype=sdt),
        force: wp.array3d(dtype=wp.vec3),
        body_force: wp.array(dtype=wp.vec3),
        wall_velocity: wp.array(dtype=wp.vec3),
        first: int,
        chunks: int,
        chunk_size: int,
        partial: wp.array(dtype=wp.vec3),
    ):
        column, t = wp.tid()
        nx = g.shape[3]
        plane = nx * g.shape[2]
        k = first + column // chunks
        chunk = column % chunks
        acc = wp.vec3()
        cell = chunk * chunk_size + t
        end = wp.min((chunk + 1) * chunk_size, plane)
        while cell < end:
            i = cell % nx
            j = cell // nx
            rho, u = lat.moments(lat.pull(g, wall_velocity, k, j, i), lat.cell_force(force, body_force, k, j, i))
            acc += rho * u
            cell += wp.block_dim()
        s = wp.tile_sum(wp.tile(acc, preserve_type=True))
        if t == 0:
            partial[column] = s[0]

    return total_momentum
