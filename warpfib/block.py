"""Which planes of the lattice one Fluid holds: the whole grid, or a slab of it (warpfib.parallel).

The grid is split along z only. A block holds the local planes 0 .. planes - 1, which are the
global planes origin .. origin + planes - 1 (wrapped on a periodic z axis); local planes
[first, last) are its own, the others ghost planes holding copies of its neighbours' boundary
planes, so that its own cells stream as they would in the whole grid. Device code reads it as
`kernels.block.BlockGrid`.
"""

from dataclasses import dataclass

import warp as wp

from warpfib.kernels.block import BlockGrid


@dataclass(frozen=True)
class Block:
    """shape: the global (nx, ny, nz); periodic: the global axes' (bool, bool, bool)."""

    shape: tuple
    periodic: tuple
    origin: int
    planes: int
    first: int
    last: int

    @classmethod
    def whole(cls, shape, periodic) -> "Block":
        nz = int(shape[2])
        return cls(tuple(int(n) for n in shape), tuple(bool(p) for p in periodic), 0, nz, 0, nz)

    @property
    def own(self) -> tuple:
        """The global planes (z0, z1) the block owns."""
        return self.origin + self.first, self.origin + self.last

    @property
    def cells(self) -> int:
        """Cells of the whole grid."""
        nx, ny, nz = self.shape
        return nx * ny * nz

    def global_planes(self) -> list:
        """Global plane of each local plane."""
        nz = self.shape[2]
        return [(self.origin + k) % nz for k in range(self.planes)]

    def grid(self) -> BlockGrid:
        g = BlockGrid()
        g.dims = wp.vec3i(*self.shape)
        g.periodic = wp.vec3i(*(int(p) for p in self.periodic))
        g.origin, g.planes, g.first, g.last = self.origin, self.planes, self.first, self.last
        return g
