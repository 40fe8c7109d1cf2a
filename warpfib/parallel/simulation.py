"""A Simulation over several processes: each steps one slab of the lattice, all step every body.

Every process keeps every body and runs the same body update on the same loads, so the bodies
stay identical everywhere; what each slab adds to a load (immersed boundary, internal momentum,
contacts) is an integer fixed-point sum, added over all slabs by MPI, so the loads are the
single-process loads bit for bit. The checkpoint holds the whole grid (the slab fluid's part of
the State gathers it on rank 0, warpfib/parallel/fluid.py), so a run can resume on any number
of processes.
"""

from warpfib.parallel.comm import SlabComm
from warpfib.parallel.fluid import SlabFluid
from warpfib.parallel.slab import neighbours, slab_block
from warpfib.simulation import Simulation


class SlabSimulation(Simulation):
    """The Simulation of `scene` as rank `world.rank` of `world.size` holds it."""

    def __init__(self, scene, device, world):
        self.world = world
        super().__init__(scene, device)

    def _make_fluid(self, config, device) -> SlabFluid:
        w = self.world
        block = slab_block(config.shape, config.periodic, w.size, w.rank)
        below, above = neighbours(w.rank, w.size, config.periodic[2])
        return SlabFluid(config, block, SlabComm(w, below, above, device), device)
