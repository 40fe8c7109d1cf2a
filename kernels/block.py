"""Device side of a lattice block (warpfib/block.py): where its planes lie in the global grid.

A block holds the local z planes 0 .. planes - 1, global planes origin .. origin + planes - 1
(wrapped on a periodic z axis); local planes [first, last) are its own, the rest ghost copies of
its neighbours' planes. Cell indices in a block are local: ((k_local ny) + j) nx + i.
"""

import warp as wp


@wp.struct
class BlockGrid:
    """The global grid (cells, periodic axes 1/0) and the block's planes in it."""

    dims: wp.vec3i
    periodic: wp.vec3i
    origin: int
    planes: int
    first: int
    last: int


@wp.func
def local_plane(block: BlockGrid, k: int):
    """Local plane of global plane k (0 <= k < nz), or -1 if the block does not hold it."""
    d = k - block.origin
    if block.periodic[2] != 0:
        d = (d + block.dims[2]) % block.dims[2]
    if d < 0 or d >= block.planes:
        return -1
    return d


@wp.func
def own_plane(block: BlockGrid, k_local: int):
    return k_local >= block.first and k_local < block.last


@wp.func
def owns_height(block: BlockGrid, z: float):
    """Whether height z lies in one of the block's own planes; heights outside the grid belong
    to the plane they are nearest (walled z) or wrap (periodic z), so each height has one owner."""
    n = block.dims[2]
    k = int(wp.floor(z))
    if block.periodic[2] != 0:
        k = ((k % n) + n) % n
    else:
        k = wp.clamp(k, 0, n - 1)
    return own_plane(block, local_plane(block, k))


@wp.func
def near_height(block: BlockGrid, z: float, reach: float):
    """Whether height z lies within `reach` of the heights the block owns (owns_height)."""
    n = float(block.dims[2])
    z0 = float(block.origin + block.first)
    z1 = float(block.origin + block.last)
    if block.periodic[2] != 0:
        h = z - n * wp.floor(z / n)
        if h >= z0 and h < z1:
            return True
        below = z0 - h
        if below < 0.0:
            below += n
        above = h - z1
        if above < 0.0:
            above += n
        return wp.min(below, above) < reach
    if z0 > 0.0 and z <= z0 - reach:
        return False
    return not (z1 < n and z >= z1 + reach)
