"""The processes of a run under mpiexec, as warpfib.run and warpfib.cli use them
(warpfib.parallel.team() makes it; warpfib.run.ALONE is the one-process counterpart).

Rank 0 is the root: it sets up, reads and writes the run directory, prints, and shares what it
read; every process steps its slab, makes every output row and checkpoint state with the others
(their sums are over all slabs) and takes the root's chunk of steps, so that all reach the same
steps together. A process that fails prints why and ends the job (`World.abort`): no process is
left waiting for one that is gone.
"""

import sys
import traceback

from mpi4py import MPI

from warpfib.parallel.comm import World
from warpfib.parallel.simulation import SlabSimulation


class Team(World):
    """What a run of several processes does differently: their device, the checkpoint's record
    of it, the decomposed simulation, and how a failing process ends the job."""

    def recorded(self, requested, device) -> str:
        """The device a checkpoint names: the one asked for, else "cuda" (each process its GPU,
        as a resume on another number of processes asks) or "cpu"."""
        return str(requested) if requested else ("cuda" if device.is_cuda else "cpu")

    def simulation(self, scene, device) -> SlabSimulation:
        return SlabSimulation(scene, device, self)

    def explain(self, error: BaseException):
        """Print why this process stopped: one line for an MPI error (what a process meets when
        another of the job is gone), the traceback of anything else."""
        if isinstance(error, MPI.Exception):
            print(
                f"warpfib: rank {self.rank} of {self.size}: MPI failed ({error.Get_error_string().strip()}); "
                "another process of the job has probably ended",
                file=sys.stderr,
            )
        else:
            traceback.print_exception(error)

    def fail(self, status: int):
        """Take the whole job down with this process's exit status (its message is printed)."""
        sys.stdout.flush()
        sys.stderr.flush()
        self.abort(status)
