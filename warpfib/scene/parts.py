"""The frozen dataclasses of a scene's parts: its domain, fluid, particles, forcing, contacts,
flow and output (warpfib.scene.model's `Scene` holds them; warpfib.scene.sections reads them)."""

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from warpfib import units
from warpfib.scene.placement import body_x


STRENGTH_STREAM = 1  # the spawn key of the fibers' strengths among the seed's streams


def _readonly(array) -> np.ndarray:
    array = np.array(array, dtype=np.float64)
    array.flags.writeable = False
    return array


@dataclass(frozen=True)
class Domain:
    """shape: (nx, ny, nz) cells; faces: "wall" | "periodic" for the x, y and z axes;
    wall_velocity: {face: (u, v, w)} of moving walls."""

    shape: tuple
    faces: tuple
    wall_velocity: dict = dataclasses.field(default_factory=dict)

    @property
    def periodic(self) -> np.ndarray:
        return np.array([kind == "periodic" for kind in self.faces])

    @property
    def volume(self) -> int:
        return math.prod(self.shape)


@dataclass(frozen=True)
class FluidSettings:
    tau: float
    collision: str
    storage: str

    @property
    def viscosity(self) -> float:
        return units.viscosity(self.tau)


@dataclass(frozen=True, eq=False)  # arrays inside: compare by identity
class Particles:
    """Particles of one shape and material. positions: (n, 3) centres in cells; quaternions:
    (n, 4) (x, y, z, w), body -> world, the body x axis being the cylinder axis. length is
    None for spheres; segments, bending_stiffness (EI, lattice units) and bending (the model,
    warpfib/fiber.py) None for rigid ones. sigma and chi: the flexibility groups of flexible
    ones (warpfib.units), as given, or from EI where it was given instead; sigma where gravity
    pulls particles of gamma > 1, chi in a held [flow], else None. clamp: each cylinder is a cantilever clamped to a wall
    at its body x1 = -l/2 end (fixed). settled: the poses are those of a bed at rest
    (warpfib.bed.on_bed), whose particles touch each other and the walls by construction.
    break_strain: the flexural strain at which a rod's joint breaks (None: fibers do not
    break); break_weibull_modulus: the Weibull modulus of the fibers' strengths about it (None:
    all equal); seed: that of random placement and of the strengths."""

    shape: str
    diameter: float
    length: float | None
    gamma: float
    rigid: bool
    motion: str
    clamp: bool = False
    segments: int | None = None
    bending_stiffness: float | None = None
    sigma: float | None = None
    chi: float | None = None
    bending: str | None = None
    positions: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    quaternions: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 4)))
    settled: bool = False
    break_strain: float | None = None
    break_weibull_modulus: float | None = None
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "positions", _readonly(self.positions))
        object.__setattr__(self, "quaternions", _readonly(self.quaternions))

    @property
    def count(self) -> int:
        return len(self.positions)

    @property
    def volume(self) -> float:
        """Volume of one particle, cells."""
        if self.shape == "sphere":
            return math.pi * self.diameter**3 / 6.0
        return math.pi * self.diameter**2 * self.length / 4.0

    @property
    def mass(self) -> float:
        """Mass of one particle, gamma times the displaced fluid (fluid density 1)."""
        return self.gamma * self.volume

    @property
    def break_strains(self) -> np.ndarray:
        """(count,) the flexural strain each fiber as built breaks at (indexed as the fibers, a
        segment row's `home`; its fragments keep it): break_strain, or Weibull draws of modulus
        break_weibull_modulus and scale break_strain; inf where fibers do not break. The draws
        come from a stream of their own of the seed, so that the placement's draws are the same
        with or without them."""
        if self.break_strain is None:
            return np.full(self.count, np.inf)
        if self.break_weibull_modulus is None:
            return np.full(self.count, self.break_strain)
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(STRENGTH_STREAM,)))
        return self.break_strain * rng.weibull(self.break_weibull_modulus, self.count)

    @property
    def axes(self) -> np.ndarray:
        """(n, 3) world direction of each body x axis."""
        return body_x(self.quaternions)


@dataclass(frozen=True)
class Forcing:
    iterations: int = 1
    marker_spacing: float = 0.5
    kernel: str = "trilinear"


@dataclass(frozen=True)
class ContactSettings:
    """Marker contact forces (Derksen 2020, Table 2; lattice units): elastic spring k, delta0, lam;
    lubrication kn, kt over gaps below delta_d, saturated at delta_sat. See warpfib.contacts."""

    enabled: bool = True
    k: float = 5.0
    delta0: float = 0.5
    lam: float = 0.5
    kn: float = 5.0
    delta_d: float = 1.0
    delta_sat: float = 0.2
    kt: float = 0.5


@dataclass(frozen=True)
class Flow:
    """A flow held at superficial velocity U (lattice units) along the periodic axis (0, 1, 2)."""

    superficial_velocity: float
    axis: int


@dataclass(frozen=True)
class Output:
    interval: int = 100
    dir: str = "output"
    checkpoint: int = 1000
