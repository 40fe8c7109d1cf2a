"""Runs over several processes: `mpiexec -n R warpfib run SCENE` splits the lattice into R slabs
along z, one a process, each on its own device (the GPU of its rank on its node, or the CPU).

  comm.py        the processes (World) and a slab's links to its neighbours and to all (SlabComm)
  slab.py        which planes each rank owns, its ghost planes, the limits on R
  halo.py        the lattice's halo exchange after each step
  fluid.py       SlabFluid: the Fluid of one slab
  simulation.py  SlabSimulation: every body on every process, the slabs' loads summed
  team.py        what `warpfib run` and `resume` do differently under mpiexec

mpi4py is imported only when a launcher started more than one process (`launched()`), so a run
in one process needs neither mpi4py nor an MPI.
"""

import os

# Set by the launchers for every process they start: MPICH's and Intel's (PMI), Open MPI,
# MVAPICH, Slurm's srun.
LAUNCHER_SIZE = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MV2_COMM_WORLD_SIZE", "SLURM_STEP_NUM_TASKS")


def launched() -> int:
    """How many processes the launcher started (1 without one)."""
    for name in LAUNCHER_SIZE:
        value = os.environ.get(name, "")
        if value.isdigit():
            return int(value)
    return 1


def team():
    """The Team of the processes a launcher started, or None for one process (mpi4py is then
    not imported); ImportError with what to install if mpi4py is missing."""
    size = launched()
    if size <= 1:
        return None
    try:
        from warpfib.parallel.team import Team
    except ImportError as err:
        raise ImportError(
            f"{size} processes were started, which needs mpi4py and an MPI: pip install 'warpfib[mpi]' ({err})"
        ) from None
    return Team()
