"""Device code of flow-rate control: the fluid's total momentum, reduced on the device, and the
controller that sets the body force from it (warpfib/flow.py).

The momentum of a cell is rho u = sum_q f_q c_q + F/2 of the streamed populations with the
cell's force F (Guo), i.e. the momentum the next collision sees. Its sum over the grid,
divided by the cell count, is the mean mass flux: rho times the superficial velocity Q / A
along a periodic axis (every cross-section carries the same Q in a steady flow).

Both kernels are launched every step and return at once unless the device's step count
(kernels/clock.py) is a multiple of their `interval`, so that every step launches the same.
"""

import functools

import warp as wp

from warpfib.kernels.lattice import make_lattice_kernels

FORCE = wp.constant(0)  # entries of the controller's float64 state: the body force along the axis
VELOCITY = wp.constant(1)  # and the superficial velocity measured at the last update (NaN before it)


@wp.struct
class Controller:
    """The controller of warpfib/flow.py: the flow axis, the cells the momentum is averaged over,
    the target superficial velocity U*, the response time T (steps) and its state (FORCE,
    VELOCITY)."""

    axis: int
    cells: wp.float64
    target: wp.float64
    response: wp.float64
    state: wp.array(dtype=wp.float64)


@functools.cache
def make_total_momentum(storage: str, periodic: tuple, force_field: bool, moving_walls: bool):
    """Kernel writing each block's share of sum_cells rho u into partial[chunk].

    Launched tiled over [planes x chunks a plane]: one block reduces `chunk_size` consecutive
    cells (x fastest) of one z plane, planes first .. first + planes - 1; the partial sums are
    added in order, so the total is the same on every run (float atomics would add them in
    whatever order the blocks finish), and a chunk never spans two slabs of a decomposed
    lattice, which therefore add the same partial sums. Only at steps that are multiples of
    `interval`.
    """
    lat = make_lattice_kernels(storage, periodic, force_field, moving_walls)

    @wp.kernel(enable_backward=False, module="unique", module_options={"max_unroll": 64})
    def total_momentum(
        cells: lat.Reduction,
        first: int,
        clock: wp.array(dtype=int),
        interval: int,
        partial: wp.array(dtype=wp.vec3),
    ):
        column, t = wp.tid()
        if clock[0] % interval != 0:
            return
        chunks = cells.chunks
        chunk_size = cells.chunk_size
        nx = cells.fields.populations.shape[3]
        plane = nx * cells.fields.populations.shape[2]
        k = first + column // chunks
        chunk = column % chunks
        acc = wp.vec3()
        cell = chunk * chunk_size + t
        end = wp.min((chunk + 1) * chunk_size, plane)
        while cell < end:
            i = cell % nx
            j = cell // nx
            rho, u = lat.collision_moments(cells.fields, k, j, i)
            acc += rho * u
            cell += wp.block_dim()
        s = wp.tile_sum(wp.tile(acc, preserve_type=True))
        if t == 0:
            partial[column] = s[0]

    return total_momentum


@wp.kernel(enable_backward=False)
def hold_flow_rate(
    clock: wp.array(dtype=int),
    interval: int,
    partial: wp.array(dtype=wp.vec3),
    control: Controller,
    body_force: wp.array(dtype=wp.vec3),
):
    """One thread, at steps that are multiples of `interval` (h): the controller of warpfib/flow.py.

        U = (sum of the partial sums along axis, in order) / cells
        D = F_last - (U - U_last) / h  (0 at the first update),   F = D + (U* - U) / T

    in float64; the body force becomes F along the axis (float32)."""
    if clock[0] % interval != 0:
        return
    axis = control.axis
    total = wp.float64(0.0)
    for k in range(partial.shape[0]):
        total += wp.float64(partial[k][axis])
    velocity = total / control.cells
    state = control.state
    last = state[VELOCITY]
    friction = wp.float64(0.0)
    if not wp.isnan(last):
        friction = state[FORCE] - (velocity - last) / wp.float64(interval)
    state[VELOCITY] = velocity
    force = friction + (control.target - velocity) / control.response
    state[FORCE] = force
    along = wp.vec3()
    along[axis] = float(force)
    body_force[0] = along
