"""The lattice's halo exchange: after each step, the populations that cross a slab face.

Of the 19 populations of a boundary plane, the neighbour's cells pull only the five that move
towards them (kernels/halo.py), so each face sends 5 values a cell of one plane and receives
them into its ghost plane; the ghost cells' other populations are never read by an own cell.
"""

import warp as wp

from warpfib.kernels.halo import make_face_kernels


class LatticeHalo:
    """Face buffers of one slab's Fluid and the exchange through its SlabComm."""

    def __init__(self, fluid, comm):
        self.fluid, self.comm, self.block = fluid, comm, fluid.block
        self._pack, self._unpack = make_face_kernels(fluid.config.storage)
        _, ny, nx = fluid.grid
        dt, d = fluid.kernels.dtype, fluid.device
        self.faces = [
            wp.zeros((5, ny, nx), dtype=dt, device=d) for _ in range(4)
        ]  # up send, up recv, down send, down recv

    def exchange(self):
        """Fill both ghost planes of the current populations from the neighbours."""
        g, b, d = self.fluid.populations, self.block, self.fluid.device
        up_send, up_recv, down_send, down_recv = self.faces
        shape = up_send.shape
        wp.launch(self._pack, shape, [g, b.last - 1, 1, up_send], device=d)
        wp.launch(self._pack, shape, [g, b.first, 0, down_send], device=d)
        self.comm.exchange(up_send, up_recv, down_send, down_recv)
        if b.first > 0:  # the lower ghost plane takes what the slab below sent up
            wp.launch(self._unpack, shape, [up_recv, b.first - 1, 1, g], device=d)
        if b.last < b.planes:
            wp.launch(self._unpack, shape, [down_recv, b.last, 0, g], device=d)
