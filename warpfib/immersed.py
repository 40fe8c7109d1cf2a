"""Host side of the immersed boundary: launches the forcing of one step and returns loads.

Markers are given as device arrays, sorted by body and by bending segment so that each
segment's markers form one contiguous range (`segment_start`). Everything is allocated once.
"""

import numpy as np
import warp as wp

from warpfib.kernels import ibm

SEGMENT_BLOCK = 64  # threads reducing one segment's markers
STAMPS = 1 << 30  # stencil stamps cycle through 1 .. STAMPS (the grid starts at -1: no step)


class ImmersedBoundary:
    """Direct forcing of marker velocities onto a Fluid (which must have a force field)."""

    def __init__(self, fluid, weight: np.ndarray, segment_start: np.ndarray, segment_body: np.ndarray, iterations=1):
        if not fluid.config.force_field:
            raise ValueError("the fluid needs force_field=True for an immersed boundary")
        if iterations < 1:
            raise ValueError(f"forcing iterations = {iterations} is not allowed; give an integer >= 1")
        self.fluid = fluid
        self.iterations = int(iterations)
        d = fluid.device
        n = len(weight)
        self.n_markers = n
        self.weight = wp.array(np.asarray(weight, np.float32), dtype=float, device=d)
        self.segment_start = wp.array(np.asarray(segment_start, np.int32), dtype=int, device=d)
        self.segment_body = wp.array(np.asarray(segment_body, np.int32), dtype=int, device=d)
        self.n_segments = len(segment_body)
        self.d_force = wp.zeros(n, dtype=wp.vec3, device=d)
        self.marker_force = wp.zeros(n, dtype=wp.vec3, device=d)
        self.segment_force = wp.zeros(self.n_segments, dtype=wp.vec3, device=d)
        self.segment_torque = wp.zeros(self.n_segments, dtype=wp.vec3, device=d)
        cfg = fluid.config
        nx, ny, nz = cfg.shape
        self.dims = wp.vec3i(nx, ny, nz)
        self.periodic = wp.vec3i(*(int(p) for p in cfg.periodic))
        self._prepare_nodes = ibm.make_prepare_nodes(cfg.storage, cfg.periodic, fluid.moving_walls)
        # Per cell, IB scenes only (40 B): the step number of the last stamp, u* where stamped,
        # and the force field's fixed-point sums (kernels/fixed_point.py).
        self._node_stamp = wp.full(fluid.grid, -1, dtype=int, device=d)
        self._node_u = wp.zeros(fluid.grid, dtype=wp.vec3, device=d)
        self._acc = wp.zeros((fluid.cells, 3), dtype=wp.int64, device=d)
        self._stamp = 0  # 1 .. STAMPS, cycling

    def apply(self, pos: wp.array, target: wp.array, body_pos: wp.array):
        """Force the fluid toward the target velocities at marker positions; fill segment loads.

        After this call `fluid.force` holds the immersed-boundary force for the next
        stream–collide, and segment_force / segment_torque the fluid's load on each segment
        (torque about its body's centre).
        """
        fl, d, n = self.fluid, self.fluid.device, self.n_markers
        last, self._stamp = self._stamp, self._stamp % STAMPS + 1
        stamps, grid = self._node_stamp, fl.grid
        wp.launch(ibm.mark_stencils, n, [pos, self.dims, self.periodic, self._stamp, stamps], device=d)
        wp.launch(
            self._prepare_nodes, grid,
            [fl.populations, fl.body_force, fl.wall_velocity, stamps, self._stamp, last, self._node_u, fl.force, self._acc],
            device=d,
        )  # fmt: skip
        for it in range(self.iterations):
            wp.launch(
                ibm.forcing_correction,
                n,
                [pos, target, self._node_u, fl.force, self.dims, self.periodic, int(it == 0), self.d_force, self.marker_force],
                device=d,
            )
            wp.launch(ibm.spread, n, [pos, self.d_force, self.weight, self.dims, self.periodic, self._acc], device=d)
            wp.launch(ibm.settle_nodes, grid, [stamps, self._stamp, self._acc, fl.force], device=d)
        wp.launch_tiled(
            ibm.segment_loads,
            dim=[self.n_segments],
            inputs=[self.segment_start, self.segment_body, pos, self.marker_force, self.weight, body_pos,
             self.segment_force, self.segment_torque],  # fmt: skip
            block_dim=SEGMENT_BLOCK,
            device=d,
        )


class InternalMomentum:
    """Fluid momentum inside each body (Kempe & Froehlich 2012), summed on the device.

    Bodies are cylinders (axis = body x) or spheres; each step `measure()` fills the per-chunk
    partial sums `linear` and `angular` (n, chunks), about the body centre, from the velocity
    the next collision sees; `totals()` adds them up on the host (the body update adds them up
    on the device, kernels/coupling.py).
    """

    BLOCK = 256
    CHUNK = 4096  # cells per block

    def __init__(self, fluid, radius, half_length, sphere):
        self.fluid = fluid
        d = fluid.device
        self.n = len(radius)
        self.radius = wp.array(np.asarray(radius, np.float32), dtype=float, device=d)
        self.half_length = wp.array(np.asarray(half_length, np.float32), dtype=float, device=d)
        self.sphere = wp.array(np.asarray(sphere, np.int32), dtype=int, device=d)
        # Every orientation's box has half sides h <= |(half length, radius)| + 1, so at most
        # floor(2 h) + 3 cells a side (one more against float32 rounding).
        reach = np.hypot(np.where(np.asarray(sphere) != 0, 0.0, half_length), radius)
        side = np.floor(2.0 * (reach + 1.0)) + 4
        self.chunks = int(-(-int(side.max()) ** 3 // self.CHUNK))
        self.linear = wp.zeros((self.n, self.chunks), dtype=wp.vec3, device=d)
        self.angular = wp.zeros((self.n, self.chunks), dtype=wp.vec3, device=d)
        cfg = fluid.config
        self.periodic = wp.vec3i(*(int(p) for p in cfg.periodic))
        self._kernel = ibm.make_internal_momentum(cfg.storage, cfg.periodic, cfg.force_field, fluid.moving_walls)

    def measure(self, body_pos: wp.array, body_quat: wp.array):
        """Fill linear/angular from the bodies' float32 positions and orientations (device arrays)."""
        fl = self.fluid
        wp.launch_tiled(
            self._kernel,
            dim=[self.n, self.chunks],
            inputs=[fl.populations, fl.force, fl.body_force, fl.wall_velocity, self.CHUNK, self.periodic, body_pos,
                    body_quat, self.radius, self.half_length, self.sphere, self.linear, self.angular],  # fmt: skip
            block_dim=self.BLOCK,
            device=fl.device,
        )

    def totals(self) -> tuple:
        """(linear, angular) momentum inside each body, (n, 3) float64 on the host."""
        return tuple(a.numpy().astype(np.float64).sum(axis=1) for a in (self.linear, self.angular))
