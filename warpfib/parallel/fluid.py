"""One slab of a decomposed lattice: a Fluid over the slab's planes and its ghost planes.

The slab's Fluid is an ordinary one over (nx, ny, planes) cells with the global faces: a
periodic z axis stays periodic (the wrap then joins the two ghost planes, whose cells nobody
reads), a walled z axis keeps its walls, which only the first and the last slab touch (the
others' outer planes are ghosts). After every step and every change of the populations the halo
is exchanged, so the own cells stream exactly as in the whole grid: the same kernel, the same
bits. Its steps are launched one by one (MPI between them), not replayed as a CUDA graph. Its
checkpoint part (`state`, warpfib/state.py) is the whole grid's populations, gathered on rank 0.
"""

from dataclasses import replace

import numpy as np

from warpfib.fluid import Fluid
from warpfib.parallel.halo import LatticeHalo


class SlabFluid(Fluid):
    """config: the whole lattice's; block: this slab's planes (warpfib.parallel.slab); comm: its SlabComm."""

    def __init__(self, config, block, comm, device=None, stream: str | None = None):
        nx, ny, _ = config.shape
        super().__init__(replace(config, shape=(nx, ny, block.planes)), device, stream)
        self.block, self.comm = block, comm
        self.replay.on = False  # its steps call MPI between kernels
        self.halo = LatticeHalo(self, comm)
        self.halo.exchange()

    @property
    def own(self) -> slice:
        """The own planes of local arrays indexed [z, ...]."""
        return slice(self.block.first, self.block.last)

    def step(self):
        super().step()
        self.halo.exchange()

    def set_equilibrium(self, rho=1.0, u=(0.0, 0.0, 0.0)):
        """As Fluid's, with rho and u given over the whole grid (or uniform)."""
        if np.ndim(rho) or np.ndim(u) > 1:
            planes = self.block.global_planes()
            rho = np.broadcast_to(np.asarray(rho, dtype=np.float32), self.block.shape)[:, :, planes]
            u = np.broadcast_to(np.asarray(u, dtype=np.float32), (*self.block.shape, 3))[:, :, planes]
        super().set_equilibrium(rho, u)
        self.halo.exchange()

    def state(self) -> dict:
        """The whole grid's populations (19, nz, ny, nx) on rank 0, None on the others."""
        own = np.ascontiguousarray(self.populations.numpy()[:, self.own])
        parts = self.comm.comm.gather(own, root=0)
        return {"fluid/populations": None if parts is None else np.concatenate(parts, axis=1)}

    def load_state(self, state: dict):
        """The whole grid's populations, given on rank 0 (the others' states may lack them)."""
        self._restore(state.get("fluid/populations"))

    def _restore(self, populations):
        """Scatter the whole grid's populations, given on rank 0 (None elsewhere), to the slabs."""
        comm = self.comm.comm
        owns = comm.gather(self.block.own, root=0)
        parts = None if populations is None else [np.ascontiguousarray(populations[:, z0:z1]) for z0, z1 in owns]
        own = comm.scatter(parts, root=0)
        local = self.populations.numpy().copy()
        local[:, self.own] = own
        super()._restore(local)
        self.halo.exchange()

    def nonfinite_cells(self) -> int:
        """Cells of the whole grid with a non-finite population (the slabs' own planes counted)."""
        return int(self.comm.comm.allreduce(self._count_nonfinite(self.populations[:, self.own])))

    def mass(self) -> float:
        """Total mass of the whole grid (the slabs' float64 sums added)."""
        own = float(self.populations.numpy()[:, self.own].astype(np.float64).sum())
        return self.comm.total(own) + self.block.cells

    def density(self) -> np.ndarray:
        """Density of the own planes, (nx, ny, z1 - z0)."""
        return super().density()[:, :, self.own]

    def velocity(self) -> np.ndarray:
        """Velocity of the own planes, (nx, ny, z1 - z0, 3)."""
        return super().velocity()[:, :, self.own]
