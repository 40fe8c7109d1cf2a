"""The lattice-Boltzmann fluid on one device: validated configuration, buffers, step.

All arrays are allocated once in the constructor; `step()` launches one fused kernel, swaps
two population buffers and ticks the clock (warpfib/state.py), so a pair of steps returns to the
same buffers and `advance()` replays it as one graph on CUDA (warpfib/replay.py).
"""

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpfib.block import Block
from warpfib.kernels.health import make_count_nonfinite
from warpfib.kernels.lattice import FACES, Q, STORAGE_DTYPES, make_lattice_kernels
from warpfib.replay import PairReplay
from warpfib.state import Clock

COLLISIONS = ("bgk", "trt")
FACE_KINDS = ("wall", "periodic")
MAGIC_TRT = 3.0 / 16.0  # wall at mid-link independent of tau for halfway bounce-back


@dataclass(frozen=True)
class LatticeConfig:
    """What defines a lattice run; invalid values raise ValueError naming the parameter.

    shape: (nx, ny, nz) cells. faces: face name ("x-", "x+", ...) -> "wall" | "periodic";
    faces not given are periodic. wall_velocity: face name -> tangential velocity of that wall.
    body_force: uniform force density added in every cell (lattice units).
    force_field: whether a per-cell force field is added (the immersed boundary needs it).
    """

    shape: tuple
    tau: float
    collision: str = "trt"
    storage: str = "fp32"
    faces: dict = field(default_factory=dict)
    wall_velocity: dict = field(default_factory=dict)
    body_force: tuple = (0.0, 0.0, 0.0)
    force_field: bool = False

    def __post_init__(self):
        shape = tuple(self.shape)
        if len(shape) != 3 or any(not isinstance(n, (int, np.integer)) or isinstance(n, bool) for n in shape):
            raise ValueError(f"shape = {self.shape!r} is not allowed: give three integers (nx, ny, nz), each >= 3")
        for axis, n in zip("xyz", shape):
            if n < 3:
                raise ValueError(f"shape: n{axis} = {n} is not allowed; every grid dimension must be >= 3")
        object.__setattr__(self, "shape", tuple(int(n) for n in shape))
        if not isinstance(self.tau, (int, float)) or not np.isfinite(self.tau) or self.tau <= 0.5:
            raise ValueError(
                f"tau = {self.tau!r} is not allowed: tau must be a number > 0.5 (viscosity (tau - 1/2)/3 > 0)"
            )
        if self.collision not in COLLISIONS:
            raise ValueError(f"collision = {self.collision!r} is not allowed; choose one of {', '.join(COLLISIONS)}")
        if self.storage not in STORAGE_DTYPES:
            raise ValueError(f"storage = {self.storage!r} is not allowed; choose one of {', '.join(STORAGE_DTYPES)}")
        for name, kind in self.faces.items():
            if name not in FACES:
                raise ValueError(f"faces: unknown face {name!r}; faces are {', '.join(FACES)}")
            if kind not in FACE_KINDS:
                raise ValueError(f"faces: {name} = {kind!r} is not allowed; choose one of {', '.join(FACE_KINDS)}")
        for axis in "xyz":
            lo, hi = self.face(f"{axis}-"), self.face(f"{axis}+")
            if lo != hi:
                raise ValueError(
                    f"faces: {axis}- = {lo!r} but {axis}+ = {hi!r}; an axis is periodic on both faces or walled on both"
                )
        for name, vel in self.wall_velocity.items():
            if name not in FACES or self.face(name) != "wall":
                raise ValueError(
                    f"wall_velocity: {name!r} is not a wall face; walls here: {', '.join(self.walls) or 'none'}"
                )
            normal = FACES.index(name) // 2
            if len(vel) != 3 or vel[normal] != 0.0:
                raise ValueError(f"wall_velocity: {name} = {vel!r}; give three numbers with zero normal component")
        if len(self.body_force) != 3:
            raise ValueError(f"body_force = {self.body_force!r}; give three numbers")

    def face(self, name: str) -> str:
        return self.faces.get(name, "periodic")

    @property
    def walls(self) -> tuple:
        return tuple(f for f in FACES if self.face(f) == "wall")

    @property
    def periodic(self) -> tuple:
        return tuple(self.face(f"{a}-") == "periodic" for a in "xyz")

    @property
    def viscosity(self) -> float:
        return (self.tau - 0.5) / 3.0

    @property
    def omegas(self) -> tuple:
        """(omega_plus, omega_minus); BGK relaxes both parts at 1/tau."""
        omega_plus = 1.0 / self.tau
        if self.collision == "bgk":
            return omega_plus, omega_plus
        return omega_plus, 1.0 / (MAGIC_TRT / (self.tau - 0.5) + 0.5)


# The stream–collide kernels (kernels/lattice.py: the same populations, streamed differently),
# each with the threads a block it runs at, and the kernel each storage runs: the fastest of
# `python tools/bench_lattice.py --device cuda:0` on an H200 (Warp 1.20.1), in MLUPS
# (branch at 256 threads a block / branch at 128 / select at 256):
#   fp32  256^3 periodic 22507 / 22968 / 22404   251 x 251 x 240 walled tank 19232 / 20107 / 19098
#   fp16  256^3 periodic 22314 / 23259 / 22191   251 x 251 x 240 walled tank 11138 / 11733 / 18597
# In fp16 the walls slow `branch` to 0.58x of fp32 in the tank; `select` (one load a link, no
# divergent branch) keeps 0.97x. fp16 periodic loses 5 % to branch at 128: one kernel per
# storage keeps the rule plain. Two cells a thread, a check-free interior with a checked shell,
# rows padded to 32 cells, launch bounds and 512 threads were slower on every case of that run.
STREAMS = {"branch": 128, "select": 256}
STORAGE_STREAM = {"fp32": "branch", "fp16": "select"}


class Fluid:
    """D3Q19 populations on one device with on-demand density and velocity fields."""

    def __init__(self, config: LatticeConfig, device=None, stream: str | None = None):
        """stream: the stream–collide kernel, "branch" or "select" (STREAMS); None: the storage's.
        `clock` (warpfib/state.py) counts the steps, on the host and on the device."""
        if stream is None:
            stream = STORAGE_STREAM[config.storage]
        if stream not in STREAMS:
            raise ValueError(f"stream = {stream!r} is not allowed; choose one of {', '.join(STREAMS)}")
        self.config = config
        self.stream = stream
        self.device = wp.get_device(device)
        nx, ny, nz = config.shape
        self.grid = (nz, ny, nx)  # launch and storage order: x fastest
        self.moving_walls = any(np.any(np.asarray(v) != 0.0) for v in config.wall_velocity.values())
        self.kernels = make_lattice_kernels(config.storage, config.periodic, config.force_field, self.moving_walls)
        dt = self.kernels.dtype
        d = self.device
        self._buffers = [wp.zeros((Q, nz, ny, nx), dtype=dt, device=d) for _ in range(2)]
        self._parity = 0
        # A force field of one cell stands in when the scene has none; the kernel never reads it.
        self.force = wp.zeros(self.grid if config.force_field else (1, 1, 1), dtype=wp.vec3, device=d)
        self.body_force = wp.array([config.body_force], dtype=wp.vec3, device=d)
        walls = [config.wall_velocity.get(f, (0.0, 0.0, 0.0)) for f in FACES]
        self.wall_velocity = wp.array(walls, dtype=wp.vec3, device=d)
        # The fields as one kernel argument, one a buffer: a struct is captured by value, so a
        # captured step holds the one of its buffer.
        self._lattice_fields = [self.kernels.Fields() for _ in self._buffers]
        for fields, buffer in zip(self._lattice_fields, self._buffers):
            fields.populations, fields.force = buffer, self.force
            fields.body_force, fields.wall_velocity = self.body_force, self.wall_velocity
        self._rho = self._u = None  # on-demand fields, allocated on first use: 16 B a cell
        self.clock = Clock(d)
        self.replay = PairReplay(self.step, self.clock, self.layout, on=d.is_cuda)
        # the planes held and the links to the other slabs of a decomposed run (warpfib.parallel)
        self.block, self.comm = Block.whole(config.shape, config.periodic), None

    @property
    def populations(self) -> wp.array:
        """Current shifted populations g = f - w, shape (19, nz, ny, nx)."""
        return self._buffers[self._parity]

    @property
    def fields(self):
        """The current populations, force field, body force and wall velocities as one kernel
        argument (kernels/lattice.py, make_lattice_fields)."""
        return self._lattice_fields[self._parity]

    @property
    def steps(self) -> int:
        return self.clock.step

    @property
    def cells(self) -> int:
        return int(np.prod(self.config.shape))

    def _fields(self):
        if self._rho is None:
            self._rho = wp.zeros(self.grid, dtype=wp.float32, device=self.device)
            self._u = wp.zeros(self.grid, dtype=wp.vec3, device=self.device)
        return self._rho, self._u

    def set_equilibrium(self, rho=1.0, u=(0.0, 0.0, 0.0)):
        """Initialise to equilibrium; rho (nx, ny, nz) and u (nx, ny, nz, 3) indexed [x, y, z].
        A uniform state needs no field arrays; a field is staged through the on-demand arrays."""
        if np.ndim(rho) == 0 and np.ndim(u) == 1:
            wp.launch(
                self.kernels.uniform_equilibrium,
                self.grid,
                [float(rho), wp.vec3(*u), self.populations],
                device=self.device,
            )
            return
        self._fields()
        rho = np.broadcast_to(np.asarray(rho, dtype=np.float32), self.config.shape)
        u = np.broadcast_to(np.asarray(u, dtype=np.float32), (*self.config.shape, 3))
        self._rho.assign(np.ascontiguousarray(rho.transpose(2, 1, 0)))
        self._u.assign(np.ascontiguousarray(u.transpose(2, 1, 0, 3)))
        wp.launch(self.kernels.equilibrium, self.grid, [self._rho, self._u, self.populations], device=self.device)

    def state(self) -> dict:
        """The populations, a host copy (the checkpoint's fluid/populations; on the CPU .numpy() is
        a view of the device memory, from a GPU already a copy)."""
        populations = self.populations.numpy()
        return {"fluid/populations": populations.copy() if self.device.is_cpu else populations}

    def load_state(self, state: dict):
        """The populations of `state()` (the step count is the clock's, set by its owner)."""
        self._restore(state["fluid/populations"])

    def layout(self) -> tuple:
        """The current buffer, which a step launches with (two steps return to it)."""
        return (self.populations.ptr,)

    def load_populations(self, populations: np.ndarray, steps: int):
        """Restore shifted populations (as `populations.numpy()` gave them) and the step count."""
        self._restore(populations)
        self.clock.set(steps)

    def _restore(self, populations: np.ndarray):
        if populations.shape != self.populations.shape or populations.dtype != wp.dtype_to_numpy(
            self.populations.dtype
        ):
            raise ValueError(
                f"populations of shape {populations.shape} ({populations.dtype}) do not fit this lattice "
                f"{self.populations.shape} ({self.config.storage})"
            )
        self.populations.assign(populations)
        self.force.zero_()

    def _launch_step(self, parity: int):
        args = [
            self._buffers[parity],
            self._buffers[1 - parity],
            self.force,
            self.body_force,
            self.wall_velocity,
            *self.config.omegas,
        ]
        kernel = self.kernels.stream_collide_select if self.stream == "select" else self.kernels.stream_collide
        wp.launch(kernel, self.grid, args, device=self.device, block_dim=STREAMS[self.stream])

    def step(self):
        """One stream–collide step."""
        self._launch_step(self._parity)
        self._parity = 1 - self._parity
        self.clock.tick()

    def advance(self, n: int):
        """n steps; on CUDA pairs of steps replay one captured graph (`replay`)."""
        self.replay.advance(n)

    def _macroscopic(self):
        self._fields()
        wp.launch(
            self.kernels.macroscopic,
            self.grid,
            [self.populations, self.force, self.body_force, self.wall_velocity, self._rho, self._u],
            device=self.device,
        )

    def density(self) -> np.ndarray:
        """Density, shape (nx, ny, nz), indexed [x, y, z]."""
        self._macroscopic()
        return self._rho.numpy().transpose(2, 1, 0).copy()  # numpy() aliases CPU device memory

    def velocity(self) -> np.ndarray:
        """Velocity, shape (nx, ny, nz, 3), indexed [x, y, z]."""
        self._macroscopic()
        return self._u.numpy().transpose(2, 1, 0, 3).copy()

    def nonfinite_cells(self) -> int:
        """Cells with a non-finite population (one device pass)."""
        return self._count_nonfinite(self.populations)

    def _count_nonfinite(self, populations) -> int:
        bad = wp.zeros(1, dtype=int, device=self.device)
        count = make_count_nonfinite(self.config.storage)
        wp.launch(count, populations.shape[1:], [populations, bad], device=self.device)
        return int(bad.numpy()[0])

    def mass(self) -> float:
        """Total mass, summed in float64 on the host."""
        return float(self.populations.numpy().astype(np.float64).sum()) + self.cells
