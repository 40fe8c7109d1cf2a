"""The lattice-Boltzmann fluid on one device: validated configuration, buffers, step.

All arrays are allocated once in the constructor; `step()` launches one fused kernel and swaps
two population buffers, so a pair of steps returns to the same buffers and can be replayed as
one CUDA graph (`advance()`).
"""

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpfib.block import Block
from warpfib.kernels.lattice import FACES, Q, STORAGE_DTYPES, make_lattice_kernels, shell_cells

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
            raise ValueError(f"tau = {self.tau!r} is not allowed: tau must be a number > 0.5 (viscosity (tau - 1/2)/3 > 0)")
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
                raise ValueError(f"wall_velocity: {name!r} is not a wall face; walls here: {', '.join(self.walls) or 'none'}")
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


KERNELS = ("branch", "select", "split", "split_pairs")


@dataclass(frozen=True)
class LatticeVariant:
    """How the step runs, not what it computes (every variant gives the same populations).

    kernel: "branch" (each link branches on its faces), "select" (the faces choose the load
    address, one load a link), "split" (a check-free kernel for the cells away from the faces
    and a checked one for the one-cell shell) or "split_pairs" (the same, two cells along x a
    thread away from the faces): kernels/lattice.py.
    pitch: each x row of the population arrays starts a multiple of `pitch` cells after the
    last (1: rows packed; 32 puts every row of a 251-cell-wide grid on a 64-byte boundary in
    fp16, 128 bytes in fp32; the cells past nx are never read).
    block_dim: threads a block of the stream–collide launch.
    min_blocks: 0, or compile the stream kernels for at least this many blocks a
    multiprocessor (CUDA launch bounds: fewer registers a thread, more loads in flight).
    """

    kernel: str = "branch"
    pitch: int = 1
    block_dim: int = 256
    min_blocks: int = 0

    def __post_init__(self):
        if self.kernel not in KERNELS:
            raise ValueError(f"kernel = {self.kernel!r} is not allowed; choose one of {', '.join(KERNELS)}")
        for name, lo in (("pitch", 1), ("block_dim", 1), ("min_blocks", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= 1024:
                raise ValueError(f"{name} = {value!r} is not allowed; give a whole number {lo}..1024")

    @property
    def name(self) -> str:
        return f"{self.kernel}/pitch{self.pitch}/block{self.block_dim}/min_blocks{self.min_blocks}"


class Fluid:
    """D3Q19 populations on one device with on-demand density and velocity fields."""

    def __init__(self, config: LatticeConfig, device=None, variant: LatticeVariant = LatticeVariant()):
        self.config = config
        self.variant = variant
        self.device = wp.get_device(device)
        nx, ny, nz = config.shape
        self.grid = (nz, ny, nx)  # launch and storage order: x fastest
        self.moving_walls = any(np.any(np.asarray(v) != 0.0) for v in config.wall_velocity.values())
        self.kernels = make_lattice_kernels(config.storage, config.periodic, config.force_field, self.moving_walls)
        self._stream = self.kernels.stream_kernels(variant.min_blocks, variant.block_dim)
        dt = self.kernels.dtype
        d = self.device
        pitch = -(-nx // variant.pitch) * variant.pitch
        # (19, nz, ny, nx) views of (19, nz, ny, pitch) buffers: kernels index through the strides
        self._buffers = [wp.zeros((Q, nz, ny, pitch), dtype=dt, device=d)[:, :, :, :nx] for _ in range(2)]
        self._parity = 0
        # A force field of one cell stands in when the scene has none; the kernel never reads it.
        self.force = wp.zeros(self.grid if config.force_field else (1, 1, 1), dtype=wp.vec3, device=d)
        self.body_force = wp.array([config.body_force], dtype=wp.vec3, device=d)
        walls = [config.wall_velocity.get(f, (0.0, 0.0, 0.0)) for f in FACES]
        self.wall_velocity = wp.array(walls, dtype=wp.vec3, device=d)
        self._rho = self._u = None  # on-demand fields, allocated on first use: 16 B a cell
        self._graph = None
        self.steps = 0
        # the planes held and the links to the other slabs of a decomposed run (warpfib.parallel)
        self.block, self.comm = Block.whole(config.shape, config.periodic), None

    @property
    def populations(self) -> wp.array:
        """Current shifted populations g = f - w, shape (19, nz, ny, nx)."""
        return self._buffers[self._parity]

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
            wp.launch(self.kernels.uniform_equilibrium, self.grid, [float(rho), wp.vec3(*u), self.populations], device=self.device)
            return
        self._fields()
        rho = np.broadcast_to(np.asarray(rho, dtype=np.float32), self.config.shape)
        u = np.broadcast_to(np.asarray(u, dtype=np.float32), (*self.config.shape, 3))
        self._rho.assign(np.ascontiguousarray(rho.transpose(2, 1, 0)))
        self._u.assign(np.ascontiguousarray(u.transpose(2, 1, 0, 3)))
        wp.launch(self.kernels.equilibrium, self.grid, [self._rho, self._u, self.populations], device=self.device)

    def load_populations(self, populations: np.ndarray, steps: int):
        """Restore shifted populations (as `populations.numpy()` gave them) and the step count."""
        if populations.shape != self.populations.shape or populations.dtype != wp.dtype_to_numpy(self.populations.dtype):
            raise ValueError(
                f"populations of shape {populations.shape} ({populations.dtype}) do not fit this lattice "
                f"{self.populations.shape} ({self.config.storage})"
            )
        self.populations.assign(populations)
        self.force.zero_()
        self.steps = int(steps)

    def _launch_step(self, parity: int):
        args = [self._buffers[parity], self._buffers[1 - parity], self.force, self.body_force, self.wall_velocity,
                *self.config.omegas]  # fmt: skip
        block, kernels = self.variant.block_dim, self._stream
        if self.variant.kernel.startswith("split"):
            nz, ny, nx = self.grid
            if min(self.grid) > 2:
                if self.variant.kernel == "split_pairs":
                    kernel, inner = kernels.stream_collide_interior_pairs, (nz - 2, ny - 2, (nx - 1) // 2)
                else:
                    kernel, inner = kernels.stream_collide_interior, (nz - 2, ny - 2, nx - 2)
                wp.launch(kernel, inner, args, device=self.device, block_dim=block)
            wp.launch(kernels.stream_collide_shell, shell_cells(*self.grid), args, device=self.device, block_dim=block)
            return
        kernel = kernels.stream_collide_select if self.variant.kernel == "select" else kernels.stream_collide
        wp.launch(kernel, self.grid, args, device=self.device, block_dim=block)

    def step(self):
        """One stream–collide step."""
        self._launch_step(self._parity)
        self._parity = 1 - self._parity
        self.steps += 1

    def advance(self, n: int):
        """n steps; on CUDA pairs of steps replay one captured graph."""
        if not self.device.is_cuda:
            for _ in range(n):
                self.step()
            return
        if self._graph is None:
            with wp.ScopedCapture(device=self.device) as capture:
                self._launch_step(self._parity)
                self._launch_step(1 - self._parity)
            self._graph = (capture.graph, self._parity)
        graph, parity = self._graph
        if self._parity != parity:
            self.step()
            n -= 1
        for _ in range(n // 2):
            wp.capture_launch(graph)
        self.steps += 2 * (n // 2)
        if n % 2:
            self.step()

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

    def mass(self) -> float:
        """Total mass, summed in float64 on the host."""
        return float(self.populations.numpy().astype(np.float64).sum()) + self.cells
