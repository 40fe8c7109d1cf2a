"""The slab decomposition: the z planes of the grid split into one slab a process.

Rank r owns global planes [z0, z1) (as even a split as the planes allow, in rank order from
z = 0); each slab holds one ghost plane at every face it shares with another slab, and none at
a wall: a wall face is only ever a global face, handled by the lattice kernel as in one
process. A periodic z axis joins the last slab to the first.
"""

from warpfib.block import Block

MIN_PLANES = 2  # a slab's own planes: with fewer, a periodic pair of slabs would hold one plane twice


def split(nz: int, ranks: int) -> list:
    """(z0, z1) of each rank."""
    return [(r * nz // ranks, (r + 1) * nz // ranks) for r in range(ranks)]


def check_ranks(nz: int, ranks: int):
    """ValueError naming the limit unless `ranks` slabs of `nz` planes each get MIN_PLANES."""
    largest = nz // MIN_PLANES
    if ranks > largest:
        raise ValueError(
            f"processes = {ranks} is not allowed for nz = {nz} planes: each slab needs at least "
            f"{MIN_PLANES} planes, so use 1..{largest} processes"
        )


def neighbours(rank: int, ranks: int, periodic_z: bool) -> tuple:
    """(below, above): the ranks across the slab's lower and upper faces, None at a wall."""
    below = rank - 1 if rank > 0 else (ranks - 1 if periodic_z else None)
    above = rank + 1 if rank < ranks - 1 else (0 if periodic_z else None)
    return below, above


def slab_block(shape, periodic, ranks: int, rank: int) -> Block:
    """The Block of rank `rank` of `ranks` (the whole grid for one rank)."""
    if ranks == 1:
        return Block.whole(shape, periodic)
    check_ranks(shape[2], ranks)
    z0, z1 = split(shape[2], ranks)[rank]
    below, above = neighbours(rank, ranks, periodic[2])
    lower, upper = int(below is not None), int(above is not None)
    return Block(
        tuple(shape), tuple(bool(p) for p in periodic), z0 - lower, z1 - z0 + lower + upper, lower, lower + z1 - z0
    )
