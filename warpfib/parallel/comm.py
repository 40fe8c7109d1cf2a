"""The processes of a run (mpi4py): who is where, and every transfer between them.

`World` wraps MPI.COMM_WORLD: rank, size, the rank on this node (which picks the GPU), what
root shares, the agreement of the run loop, and `abort`. `SlabComm` is what one slab needs from
its neighbours and from all: the exchange of planes across its faces and sums over all slabs.

Device arrays travel through pinned host copies unless the MPI is CUDA-aware, when MPI reads
and writes device memory itself. `cuda_aware()` asks the loaded MPI library
(MPIX_Query_cuda_support, which MPICH and Open MPI have); WARPFIB_MPI_CUDA_AWARE = 0 or 1
overrides it. Messages are sent as bytes, so fp16 populations need no MPI type.
"""

import ctypes
import os

import numpy as np
import warp as wp
from mpi4py import MPI

CUDA_AWARE_VARIABLE = "WARPFIB_MPI_CUDA_AWARE"


def _mpi_libraries() -> list:
    """Paths of the MPI libraries this process has loaded (Linux: from /proc/self/maps)."""
    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if "libmpi" in line.rsplit("/", 1)[-1]}
    except OSError:
        return []
    return sorted(p for p in paths if ".so" in p)


def cuda_aware() -> bool:
    """Whether the MPI library can read and write CUDA device memory."""
    forced = os.environ.get(CUDA_AWARE_VARIABLE)
    if forced is not None:
        return forced.strip() not in ("", "0")
    for path in _mpi_libraries():
        try:
            query = ctypes.CDLL(path).MPIX_Query_cuda_support
        except (OSError, AttributeError):
            continue
        return bool(query())
    return False


class World:
    """All processes of the run."""

    def __init__(self, comm=MPI.COMM_WORLD):
        self.comm = comm
        self.rank, self.size = comm.rank, comm.size
        self.root = self.rank == 0
        self.local_rank = comm.Split_type(MPI.COMM_TYPE_SHARED).rank

    def device(self, requested=None):
        """This process's device: `requested` as given (e.g. every process on cuda:0), or for
        None and "cuda" the GPU of its rank on this node (round robin), else the CPU."""
        if requested not in (None, "cuda"):
            return requested
        count = wp.get_cuda_device_count()
        if count:
            return f"cuda:{self.local_rank % count}"
        return requested or "cpu"  # "cuda" without a GPU: the run's device check says so

    def share(self, value):
        """Root's value on every process (pickled)."""
        return self.comm.bcast(value, root=0)

    def agree(self, chunk: int, stop: bool) -> tuple:
        """Root's chunk of steps, and whether any process was asked to stop."""
        return self.comm.bcast(chunk, root=0), bool(self.comm.allreduce(int(stop), op=MPI.MAX))

    def abort(self, status: int):
        """End every process of the job (after the caller printed why)."""
        self.comm.Abort(status)


class SlabComm:
    """A slab's links to its neighbour ranks `below` and `above` (None: a wall face) and to all."""

    def __init__(self, world: World, below, above, device):
        self.world, self.comm = world, world.comm
        self.below = MPI.PROC_NULL if below is None else below
        self.above = MPI.PROC_NULL if above is None else above
        self.device = wp.get_device(device)
        self.direct = self.device.is_cpu or cuda_aware()  # MPI reads and writes the arrays themselves
        self._staging = {}

    def exchange(self, up_send, up_recv, down_send, down_recv):
        """Planes across both faces (contiguous device arrays): up_send goes to the slab above,
        which receives it in its up_recv; down_send to the slab below, into its down_recv.
        Arrays of a wall face are not touched (they may be None)."""
        wp.synchronize_device(self.device)
        self._sendrecv(up_send, self.above, up_recv, self.below, "up")
        self._sendrecv(down_send, self.below, down_recv, self.above, "down")

    def exchange_planes(self, array: wp.array, block):
        """A local array indexed [plane, ...] (contiguous planes): its ghost planes take the
        neighbours' own planes next to them (a Block's first and last)."""
        below = array[block.first - 1] if block.first > 0 else None
        above = array[block.last] if block.last < block.planes else None
        self.exchange(array[block.last - 1], below, array[block.first], above)

    def _sendrecv(self, send, to, recv, source, way):
        sending, receiving = to != MPI.PROC_NULL, source != MPI.PROC_NULL
        if not (sending or receiving):
            return
        out = self._readable(send, f"send {way}") if sending else None
        into = (recv if self.direct else self._held(recv, f"recv {way}")) if receiving else None
        tag = 1 if way == "up" else 2
        self.comm.Sendrecv(_message(out), to, tag, _message(into), source, tag)
        if receiving and into is not recv:
            wp.copy(recv, into)

    def sum(self, array: wp.array):
        """array (int64, contiguous) summed over all processes in place: integer sums, the same
        whatever order MPI adds them in."""
        wp.synchronize_device(self.device)
        buffer = self._readable(array, "sum")
        self.comm.Allreduce(MPI.IN_PLACE, [_raw(buffer), MPI.INT64_T], op=MPI.SUM)
        if buffer is not array:
            wp.copy(array, buffer)

    def gather(self, values: np.ndarray) -> np.ndarray:
        """Every process's rows, concatenated in rank order, on every process."""
        return np.concatenate(self.comm.allgather(np.ascontiguousarray(values)))

    def total(self, value: float) -> float:
        return float(self.comm.allreduce(float(value), op=MPI.SUM))

    def extreme(self, values, largest: bool) -> np.ndarray:
        """The largest (or smallest) of every process's values, element by element."""
        values = np.array(values, dtype=np.float64)
        self.comm.Allreduce(MPI.IN_PLACE, values, op=MPI.MAX if largest else MPI.MIN)
        return values

    def _held(self, array: wp.array, role: str) -> wp.array:
        """The pinned host array of one role for arrays like `array` (made once)."""
        key = (role, array.shape, array.dtype)
        if key not in self._staging:
            self._staging[key] = wp.empty(array.shape, dtype=array.dtype, device="cpu", pinned=True)
        return self._staging[key]

    def _readable(self, array: wp.array, role: str) -> wp.array:
        """`array` itself where MPI reads it directly, else its host copy."""
        if self.direct:
            return array
        held = self._held(array, role)
        wp.copy(held, array)
        wp.synchronize_device(self.device)
        return held


def _raw(array: wp.array):
    """What MPI reads or writes: a numpy view of host memory, or the device array itself
    (CUDA array interface)."""
    return array.numpy() if array.device.is_cpu else array


def _message(array):
    return [None, 0, MPI.BYTE] if array is None else [_raw(array), MPI.BYTE]
