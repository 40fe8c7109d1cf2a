"""Host side of the immersed boundary: launches the forcing of one step and returns loads.

Markers are given as device arrays, sorted by body and by bending segment so that each
segment's markers form one contiguous range (`segment_start`). Everything is allocated once;
a step reads nothing back to the host.

On one slab of a decomposed lattice (`fluid.comm` set, warpfib.parallel) every marker is given
and the slab forces what its planes hold: the nodes in its ghost planes take (u*, rho) and,
between iterations, the force field from the neighbour that owns them, so each marker touching
the slab sees the whole grid's values; the loads, fixed-point sums of the markers whose height
the slab owns, are added over all slabs.
"""

import numpy as np
import warp as wp

from warpfib.kernels import fixed_point, ibm
from warpfib.kernels.bodies import Pose
from warpfib.kernels.fiber import Shape
from warpfib.kernels.lattice import make_cell_reduction
from warpfib.kernels.markers import follow_rows

CHUNK = 256  # markers a block forces (one segment's), with one partial load per chunk
CLAIM_BLOCK = 256  # markers a block claims nodes for, with one atomic add for their slots
STENCIL_REACH = 1.5 * np.sqrt(3.0)  # a stencil node's cell lies within this of its marker


SLOT_BYTES = 4  # a cell: the slot map
NODE_BYTES = 44  # a listed node: its cell 4, (u*, rho) 16, fixed-point force sums 24
CHUNK_BYTES = 12  # a chunk of markers: first marker, segment; a load range (one chunk or more): body


def shell_node_bound(shape: str, diameter: float, length: float, segments: int, retraction: float) -> int:
    """At most this many stencil nodes for the markers of one sphere or cylinder (axis x1, that
    diameter and length, its markers retracted by `retraction` along their normals:
    warpfib.markers), in any pose, and for a cylinder of `segments` > 1 pieces in any rigid pose
    of each piece (the bending models move each segment's markers rigidly).

    Each node's unit cell lies within 1.5 cells of a marker in every axis, so within
    r = 1.5 sqrt(3) of the markers, and the cells do not overlap: the nodes are at most the
    volume within r of the markers. A sphere's markers lie at R = d/2 - retraction, within the
    shell R - r .. R + r. A cylinder's piece spans h = l / segments along x1 (its side markers at
    radius d/2 - retraction inside that span, its cap's, the end pieces', at x1 = +-(l/2 -
    retraction) inside the radius d/2): within r of them lies its cylinder of radius d/2 + r,
    length h + 2r, less the hollow of radius d/2 - retraction - r, which runs the whole h + 2r for
    a middle piece and stops r short of a cap. The pieces' volumes add up to the bound, whatever
    the bending does to them: a straight cylinder's pieces share their ends' reach, a bent
    one's turn apart, and the linear beam's part past a slope of 1 (warpfib/fiber.py).
    """
    r = STENCIL_REACH
    if shape == "sphere":
        radius = 0.5 * diameter - retraction
        return int(np.ceil(4.0 / 3.0 * np.pi * ((radius + r) ** 3 - max(radius - r, 0.0) ** 3)))
    piece = length / segments
    outer = np.pi * (0.5 * diameter + r) ** 2 * (piece + 2.0 * r)
    hollow = np.pi * max(0.5 * diameter - retraction - r, 0.0) ** 2
    if segments == 1:  # a cap at each end
        return int(np.ceil(outer - hollow * max(length - 2.0 * (retraction + r), 0.0)))
    end = outer - hollow * max(piece - retraction, 0.0)  # a cap at one end
    middle = outer - hollow * (piece + 2.0 * r)
    return int(np.ceil(2.0 * end + (segments - 2) * middle))


# Joined bending pieces (the rod; the relaxed linear beam, which stops at a slope of 1) list
# about the nodes of the rigid cylinder (`python3 -m pytest -q -s tests/test_immersed.py -k
# shell_node_bound` prints a bent cylinder's), so they get the rigid bound with a margin. The
# bound of parted pieces costs 22.5 B a cell more in the paper's tank (`python
# tools/bench_tank.py --device cpu --steps 1 --storage fp32`), so only the clipping paper beam,
# whose pieces part past a slope of 1, is given it. A step beyond the capacity stops the run
# with its message (`ImmersedBoundary.check`).
JOINED_BENDING_MARGIN = 1.1


def body_node_bound(particles, retraction: float) -> int:
    """Stencil nodes a body of the scene's `particles` settings lists at most: the rigid bound
    (`shell_node_bound` as one piece) for rigid bodies, with JOINED_BENDING_MARGIN for pieces
    that stay joined, and the sum of its pieces' bounds for the paper beam, whose pieces part."""
    p = particles
    if p.rigid or p.shape == "sphere":
        return shell_node_bound(p.shape, p.diameter, p.length or p.diameter, 1, retraction)
    if p.bending == "paper":
        return shell_node_bound(p.shape, p.diameter, p.length, p.segments, retraction)
    return int(np.ceil(JOINED_BENDING_MARGIN * shell_node_bound(p.shape, p.diameter, p.length, 1, retraction)))


class ImmersedBoundary:
    """Direct forcing of marker velocities onto a Fluid (which must have a force field).

    weight: per marker dV_m (numpy, or a float32 device array used without a copy).
    segment_start: the load ranges' first markers, and the end; segment_body: per range the
    body (the row of the centres `apply` is given) its torque is about, on the device as
    `segment_body`. The particles' ranges come first, one a segment row (kernels/bodies.py
    `Segments`), so that `follow` hands the ranges of cut bodies to their new bodies.

    node_capacity: how many stencil nodes the step's list holds (default: every marker's 8,
    or every cell, whichever is fewer; `shell_node_bound` gives a tighter one per body, which no
    pose or bending exceeds). A step that needs more leaves the extra nodes out; `check()`
    raises then.
    """

    def __init__(
        self,
        fluid,
        weight: np.ndarray,
        segment_start: np.ndarray,
        segment_body: np.ndarray,
        iterations=1,
        node_capacity=None,
    ):
        if not fluid.config.force_field:
            raise ValueError("the fluid needs force_field=True for an immersed boundary")
        if iterations < 1:
            raise ValueError(f"forcing iterations = {iterations} is not allowed; give an integer >= 1")
        self.fluid = fluid
        self.iterations = int(iterations)
        d = fluid.device
        n = len(weight)
        self.n_markers = n
        # a float32 device array is used as it is
        self.weight = (
            weight if isinstance(weight, wp.array) else wp.array(np.asarray(weight, np.float32), dtype=float, device=d)
        )
        self.n_segments = len(segment_body)
        self.segment_force = wp.zeros(self.n_segments, dtype=wp.vec3, device=d)
        self.segment_torque = wp.zeros(self.n_segments, dtype=wp.vec3, device=d)
        # The segments' loads in fixed point (force, torque): the slabs' shares add up exactly.
        self._loads = wp.zeros((2, self.n_segments, fixed_point.COUNTED), dtype=wp.int64, device=d)
        # Chunks of at most CHUNK markers, none across a segment boundary.
        segment_start = np.asarray(segment_start, np.int64)
        starts, segments = [], []
        for s in range(self.n_segments):
            first = list(range(segment_start[s], segment_start[s + 1], CHUNK))
            starts += first
            segments += [s] * len(first)
        chunks = self._chunks = ibm.MarkerChunks()
        chunks.start = wp.array(np.array(starts + [n], np.int32), dtype=int, device=d)
        chunks.segment = wp.array(np.array(segments, np.int32), dtype=int, device=d)
        # per load range the body its torque is about, read by every step's forcing
        self.segment_body = chunks.body = wp.array(np.asarray(segment_body, np.int32), dtype=int, device=d)
        # load range r is segment row r's one item, for `follow`
        self._range_rows = wp.array(np.arange(self.n_segments + 1, dtype=np.int32), dtype=wp.int32, device=d)
        chunks.weight = self.weight
        chunks.force, chunks.torque = self._loads[0], self._loads[1]
        cfg = fluid.config
        self.block = fluid.block.grid()
        self._prepare_nodes, self._boundary_states = ibm.make_prepare_nodes(
            cfg.storage, cfg.periodic, fluid.moving_walls
        )
        _, ny, nx = fluid.grid
        # (u*, rho) of the planes next to the own ones: below, first own, last own, above
        self._planes = None if fluid.comm is None else wp.zeros((4, ny, nx), dtype=wp.vec4, device=d)
        self._claim_block = CLAIM_BLOCK if d.is_cuda else 1  # Warp runs a CPU block as one thread
        self._chunk_block = CHUNK if d.is_cuda else 1
        # The node list. Per cell: the slot map; per node: its cell, (u*, rho) and the force
        # field's fixed-point sums (kernels/fixed_point.py): SLOT_BYTES and NODE_BYTES.
        bound = min(fluid.cells, 8 * n)
        self.node_capacity = cap = bound if node_capacity is None else min(int(node_capacity), bound)
        nodes = self._nodes = ibm.Nodes()
        nodes.slot = wp.full(fluid.cells, -1, dtype=int, device=d)
        nodes.capacity = cap
        nodes.cell = wp.zeros(cap, dtype=int, device=d)
        nodes.state = wp.zeros(cap, dtype=wp.vec4, device=d)
        nodes.acc = wp.zeros((cap, 3), dtype=wp.int64, device=d)
        # nodes claimed this step (may exceed the capacity)
        self._listed = nodes.listed = wp.zeros(1, dtype=int, device=d)
        self._peak = wp.zeros(1, dtype=int, device=d)  # the most any earlier step claimed

    @property
    def nodes(self) -> int:
        """Stencil nodes of the last step (reads the device)."""
        return int(self._listed.numpy()[0])

    def check(self):
        """Raise FloatingPointError (a run stops as if diverged) if some step needed more nodes
        than the list holds, which only a capacity given below `shell_node_bound` allows (reads
        the device)."""
        needed = max(int(self._peak.numpy()[0]), self.nodes)
        if needed > self.node_capacity:
            raise FloatingPointError(
                f"immersed boundary: a step needed {needed} stencil nodes, more than the node "
                f"capacity {self.node_capacity} sized for the bodies' shapes"
            )

    def apply(self, pos: wp.array, target: wp.array, body_pos: wp.array):
        """Force the fluid toward the target velocities at marker positions; fill segment loads.

        After this call `fluid.force` holds the immersed-boundary force for the next
        stream–collide, and segment_force / segment_torque the fluid's load on each segment
        (torque about its body's centre).
        """
        fl, d, cap, nodes = self.fluid, self.fluid.device, self.node_capacity, self._nodes
        field = fl.force.flatten()  # a view: the kernels index the force field by cell
        wp.launch(ibm.release_nodes, cap, [nodes, field, self._peak], device=d)
        self._listed.zero_()
        wp.launch_tiled(
            ibm.claim_nodes,
            dim=[-(-self.n_markers // self._claim_block)],
            inputs=[pos, self.block, nodes],
            block_dim=self._claim_block,
            device=d,
        )
        wp.launch(self._prepare_nodes, cap, [fl.fields, nodes], device=d)
        if fl.comm is not None:
            self._adopt_ghost_states()
        self._loads.zero_()
        for it in range(self.iterations):
            if it and fl.comm is not None:
                fl.comm.exchange_planes(fl.force, fl.block)  # the ghost nodes' sums are the neighbours'
            wp.launch_tiled(
                ibm.force_markers,
                dim=[self._chunks.segment.shape[0]],
                inputs=[self._chunks, pos, target, body_pos, self.block, nodes, field, int(it == 0)],
                block_dim=self._chunk_block,
                device=d,
            )
            wp.launch(ibm.settle_nodes, cap, [nodes, field], device=d)
        if fl.comm is not None:
            fl.comm.sum(self._loads)
        wp.launch(
            fixed_point.read_loads,
            self.n_segments,
            [self._chunks.force, self._chunks.torque, self.segment_force, self.segment_torque],
            device=d,
        )

    def follow(self, cuts, segments):
        """After a break (kernels/bodies.py `Cuts`, Segments already rewritten), the load ranges of
        the cut bodies' segment rows take their torque about the body of their row (`segment_body`)."""
        rows = segments.body.shape[0]
        if rows > self.n_segments:
            raise ValueError(f"segments.body has {rows} rows; this immersed boundary has {self.n_segments} load ranges")
        inputs = [cuts, segments, self._range_rows, self.segment_body]
        wp.launch(follow_rows, dim=segments.count.shape[0], inputs=inputs, device=self.fluid.device)

    def _adopt_ghost_states(self):
        """(u*, rho) of the nodes in ghost planes from the slabs that own those planes."""
        fl, p = self.fluid, self._planes
        wp.launch(self._boundary_states, (2, *p.shape[1:]), [fl.fields, self.block, p], device=fl.device)
        fl.comm.exchange(p[2], p[0], p[1], p[3])
        wp.launch(ibm.adopt_ghost_states, self.node_capacity, [self._nodes, self.block, p], device=fl.device)


class InternalMomentum:
    """Fluid momentum inside each body (Kempe & Froehlich 2012), summed on the device.

    Bodies are cylinders (axis = body x) or spheres, of the given radius, half_length and
    sphere flag each (as built). Given `segments`, the bodies' ranges of bending segments
    (kernels/bodies.py `Segments`), the cylinders are measured over their bent shape (the
    segment transforms given to `measure`, one row a segment), each as the union of its range's
    pieces, a piece being one of its home template's (the body its row was built in): after a
    break each fragment is measured as the body that holds its rows now, with nothing to follow
    but Segments. Each step `measure()` fills `linear` and `angular` (n, 4), one row a body
    slot (those of `segments`, or one a body), about the body centre, from the velocity the
    next collision sees, in fixed point with a count of non-finite cells
    (kernels/fixed_point.py: summed over the slabs of a decomposed lattice, the whole grid's);
    `totals()` reads them as floats. Bent cylinders also fill `segment_linear` (a row a
    segment, 4), the linear momentum inside each segment (the rod's, warpfib/fiber.py).
    """

    BLOCK = 256
    CHUNK = 4096  # cells per block

    def __init__(self, fluid, radius, half_length, sphere, segments=None):
        self.fluid = fluid
        d = fluid.device
        built = len(radius)
        bent = self.bent = segments is not None
        solids = self._solids = ibm.Solids()
        solids.radius = wp.array(np.asarray(radius, np.float32), dtype=float, device=d)
        solids.half_length = wp.array(np.asarray(half_length, np.float32), dtype=float, device=d)
        solids.sphere = wp.array(np.asarray(sphere, np.int32), dtype=int, device=d)
        pieces = np.ones(built, np.int64)
        self.n = self.units = built  # body slots; what the kernel's blocks take: bodies, or segment rows
        if bent:
            solids.segments = segments
            templates = segments.template_count.numpy()
            pieces = templates[:built].astype(np.int64)
            if len(pieces) < built or np.any(pieces < 1):
                raise ValueError(
                    f"radius has {built} entries; give one a body as built, the "
                    f"{np.count_nonzero(templates)} bodies the segments start with"
                )
            self.n, self.units = segments.count.shape[0], segments.body.shape[0]
        # Every orientation's box of a piece has half sides h <= |(piece half length, radius)| + 1,
        # so at most floor(2 h) + 3 cells a side (one more against float32 rounding).
        piece = np.where(np.asarray(sphere) != 0, 0.0, np.asarray(half_length, np.float64) / pieces)
        side = np.floor(2.0 * (np.hypot(piece, radius) + 1.0)) + 4
        self.chunks = int(-(-(int(side.max()) ** 3) // self.CHUNK))
        self._cells = make_cell_reduction(fluid.config.storage)()  # its fields: the fluid's at each measure
        self._cells.chunk_size, self._cells.chunks = self.CHUNK, self.chunks
        segment_rows = self.units if bent else 0
        rows = 2 * self.n + segment_rows  # linear, angular, then the segments' linear
        self._sums = wp.zeros((rows, fixed_point.COUNTED), dtype=wp.int64, device=d)
        self.linear, self.angular = self._sums[: self.n], self._sums[self.n : 2 * self.n]
        self.segment_linear = self._sums[2 * self.n :] if bent else self._sums[:1]  # (a placeholder if not bent)
        solids.linear, solids.angular, solids.segment_linear = self.linear, self.angular, self.segment_linear
        cfg = fluid.config
        self.block = fluid.block.grid()
        self._kernel = ibm.make_internal_momentum(cfg.storage, cfg.periodic, cfg.force_field, fluid.moving_walls, bent)
        self._pose, self._shape = Pose(), Shape()  # the arrays `measure` is given (a straight body reads no shape)

    def measure(self, body_pos: wp.array, body_quat: wp.array, segment_offset=None, segment_quat=None):
        """Fill linear/angular from the bodies' float32 positions and orientations (device arrays)
        and, for bending cylinders, the segment transforms (a row a segment, vec3 / quat)."""
        if (segment_offset is None) == self.bent:
            raise ValueError("segment_offset / segment_quat: give them exactly when the bodies have segments")
        self._pose.position, self._pose.quat = body_pos, body_quat
        if segment_offset is not None:
            self._shape.offset, self._shape.quat = segment_offset, segment_quat
        fl = self.fluid
        self._cells.fields = fl.fields
        self._sums.zero_()
        wp.launch_tiled(
            self._kernel,
            dim=[self.units, self.chunks],
            inputs=[self._cells, self.block, self._pose, self._shape, self._solids],
            block_dim=self.BLOCK,
            device=fl.device,
        )
        if fl.comm is not None:
            fl.comm.sum(self._sums)

    def totals(self) -> tuple:
        """(linear, angular) momentum inside each body, (n, 3) float64 on the host."""
        return tuple(a.numpy()[:, :3] * fixed_point.RESOLUTION for a in (self.linear, self.angular))
