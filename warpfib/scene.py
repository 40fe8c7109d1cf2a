"""TOML scene -> validated, frozen `Scene`; every bad input is one `SceneError` naming its key.

Lattice units throughout (cell = 1, step = 1, fluid density = 1; see warpfib.units). Sections
and keys, defaults in brackets; where keys are alternatives, give exactly one of them:

[domain]      (required)
  size        = [nx, ny, nz]   cells, whole numbers >= 3             | one of these two
  size_d      = [8, 8, 12]     in particle diameters (needs [particles]); must give whole cells
  faces       = {x = "wall", y = "periodic", z = "wall"}  per axis "wall" | "periodic"
                               [an axis not named is "wall": the paper's closed boxes]
  wall_velocity = {"z+" = [u, v, 0], ...}  tangential velocity of wall faces (x-, x+, y-, ... z+)
                               [walls at rest]; e.g. opposite velocities on z- and z+ for shear
[fluid]       (required)
  tau         relaxation time > 0.5; viscosity nu = (tau - 1/2)/3
  collision   "trt" | "bgk" ["trt"]
  storage     "fp32" | "fp16" ["fp32"]
[units]       optional SI scale of the scene; tau sets the time step dt = (tau - 1/2)/3 dx^2/viscosity
  viscosity   liquid kinematic viscosity, m^2/s
  density     liquid density, kg/m^3
  diameter    particle diameter in m: particles.diameter cells, so dx = diameter / particles.diameter
[groups]      optional dimensionless input (Derksen 2020, Table 1)
  Ar          Archimedes number (gamma - 1) g d^3 / nu^2 > 0: sets gravity, along -z (paper §2)
  sigma       flexibility EI / (rho (gamma - 1) g d^5) > 0: sets the bending stiffness
              (flexible particles only; d^5, not the d^2 misprinted in Table 1: see units.sigma)
  chi         flexibility rho nu U l^2 d / EI > 0, U = flow.superficial_velocity: sets the
              bending stiffness (flexible cylinders in a [flow] only; the micro channel, §5.2)
[gravity]     optional; gravity is given at most once: gravity.g, gravity.g_si or groups.Ar [none]
  g           = [gx, gy, gz]   lattice units
  g_si        = [gx, gy, gz]   m/s^2, needs [units]
              Particles feel (m - V) g; the fluid's own hydrostatics are left out (closed boxes).
[particles]   optional; all particles share shape and material
  shape       "cylinder" | "sphere"
  diameter    d in cells > 0: the resolution of the scene
  aspect      l/d > 0 (cylinders only)
  gamma       density ratio rho_p / rho > 0 [1.0]
  rigid       true | false [true]; false (cylinders only) needs groups.sigma | groups.chi |
              bending_stiffness
  bending_stiffness   EI in lattice units > 0 (flexible only)
  segments    n_s bending segments, whole number >= 3, each >= 2 cells long [20, the paper's for
              l/d = 4, or as many as are 2 cells long if fewer] (flexible only)
  motion      "free" | "fixed" ["free"]
  clamp       true | false [false]: each cylinder's end at body x1 = -l/2 is clamped to the wall
              it touches (within 1 cell, the cylinder pointing away from it), as the fiber of the
              micro channel (§5.2, Fig. 1b): the body is fixed (motion "fixed", the default
              then) and bends as a cantilever (w = w' = 0 at the clamp). Flexible cylinders in
              [[particles.list]] only.
  placement, one of:
    count     number of particles >= 1, placed at random without overlap, at least
              max(1 cell, forcing.marker_spacing) from each other and from walls
    placement "random" ["random"] (with count)
    seed      random seed, whole number >= 0 [0] (with count)
  | [[particles.list]]  one table per particle:
    position    = [x, y, z]      centre, cells
    orientation = [x, y, z, w]   unit quaternion, body -> world  | axis = [ax, ay, az], the
                                 direction of the cylinder axis (body x) [body x along world x]
[forcing]     optional immersed-boundary settings
  iterations      direct-forcing iterations per step >= 1 [1]
  marker_spacing  cells between surface markers, 0.2..2 [0.5, paper §3.1]; > 1 gets a warning
  kernel          "trilinear" ["trilinear", paper §3.1]
[contacts]    optional marker contact forces, Derksen 2020 Table 2, lattice units
  enabled     true | false [true]
  k           elastic stiffness > 0 [5.0];      delta0   elastic range, 0 < delta0 <= delta_d [0.5]
  lam         lateral range lambda > 0 [0.5]
  kn          normal lubrication >= 0 [5.0];    delta_d  lubrication range > 0 [1.0]
  delta_sat   lubrication saturation gap, 0 < delta_sat < delta_d [0.2]
  kt          tangential lubrication >= 0 [0.5]  (kn = 0 or kt = 0 leaves that force out)
[flow]        optional: a flow held at a flow rate through a periodic channel (§5.2)
  superficial_velocity  U = Q / A > 0 along flow.axis, lattice units: a uniform body force along
              the axis is adjusted as the run goes so that the mean momentum holds U (warpfib.flow)
  axis        "x" | "y" | "z", a periodic axis of domain.faces [the only periodic axis]
[output]      optional
  interval    steps between frames >= 1 [100]
  checkpoint  steps between checkpoints, a multiple of interval, or 0 for none but the ones
              written at the end and on Ctrl-C / SIGTERM [10 x interval]
  dir         output folder, relative to the working directory ["output"]
[run]         (required)
  steps       number of time steps >= 1

Example (a small closed box, one settling cylinder):

    [domain]
    size_d = [6, 3, 6]
    [fluid]
    tau = 0.75
    [groups]
    Ar = 4.15
    [particles]
    shape = "cylinder"
    diameter = 6
    aspect = 4
    gamma = 1.25
    [[particles.list]]
    position = [18.0, 9.0, 27.0]
    axis = [1.0, 0.0, 0.0]
    [run]
    steps = 300
"""

import dataclasses
import itertools
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warpfib import units
from warpfib.fluid import COLLISIONS, FACE_KINDS, LatticeConfig
from warpfib.kernels.lattice import FACES, STORAGE_DTYPES
from warpfib.units import LatticeUnits

AXES = "xyz"
SHAPES = ("cylinder", "sphere")
MOTIONS = ("free", "fixed")
PLACEMENTS = ("random",)
KERNELS = ("trilinear",)
MARKER_SPACING_RANGE = (0.2, 2.0)  # beyond 2 cells markers leave holes wider than the trilinear stencil
DEFAULT_SEGMENTS = 20
MIN_SEGMENT_LENGTH = 2.0  # cells: shorter segments hold too few markers for a smooth load (paper §5.1)
NEAR = 1.0  # cells: closer surfaces get contact/lubrication forces at once, so `check` warns
# cells: a listed particle may reach this far past a wall, as the bounding box's sqrt(1 - a^2)
# turns round-off of 1e-16 in an axis along a wall normal into 1e-8 (a clamped end is flush)
ROUND_OFF = 1e-6
# cells: a clamped end may sit at most this far from its wall; flush is 0, the halfway
# bounce-back wall lying on the grid face. Farther, a resolved gap opens under the "clamp".
CLAMP_REACH = 1.0
PLACEMENT_TRIES = 32768  # random poses per particle before random placement gives up
PLACEMENT_BATCH = 32  # poses tested per numpy call
TAU_NEAR_HALF = 0.02
TAU_HIGH = 2.0
MACH_LIMIT = 0.1

SECTIONS = {
    "domain": ("size", "size_d", "faces", "wall_velocity"),
    "fluid": ("tau", "collision", "storage"),
    "units": ("viscosity", "density", "diameter"),
    "groups": ("Ar", "sigma", "chi"),
    "gravity": ("g", "g_si"),
    "particles": (
        "shape", "diameter", "aspect", "gamma", "rigid", "bending_stiffness", "segments", "motion", "clamp",
        "count", "placement", "seed", "list",
    ),
    "forcing": ("iterations", "marker_spacing", "kernel"),
    "contacts": ("enabled", "k", "delta0", "lam", "kn", "delta_d", "delta_sat", "kt"),
    "flow": ("superficial_velocity", "axis"),
    "output": ("interval", "dir", "checkpoint"),
    "run": ("steps",),
}  # fmt: skip
LIST_ENTRY_KEYS = ("position", "orientation", "axis")


class SceneError(ValueError):
    """A scene that cannot run; the message names the key, the bad value and what is allowed."""


# ---------------------------------------------------------------------------------------------
# Reading TOML tables with messages that name the key path


_REQUIRED = object()


def _show(value) -> str:
    """A value written as in TOML, for messages."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_show(v)}" for k, v in value.items()) + "}"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _is_integer(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _positive(value) -> bool:
    return value > 0


class _Table:
    """One TOML table with its key path and allowed keys; readers check type and range."""

    def __init__(self, data, path: str, keys: tuple):
        if not isinstance(data, dict):
            raise SceneError(f"{path} = {_show(data)} is not allowed: must be a table")
        for name in data:
            if name not in keys:
                raise SceneError(f"unknown key {path}.{name}; allowed keys in [{path}]: {', '.join(keys)}")
        self.data, self.path = data, path

    def __contains__(self, name) -> bool:
        return name in self.data

    def key(self, name: str) -> str:
        return f"{self.path}.{name}"

    def bad(self, name: str, allowed: str, note: str = "") -> SceneError:
        return SceneError(f"{self.key(name)} = {_show(self.data[name])} is not allowed: must be {allowed}{note}")

    def _read(self, name, allowed, default, valid):
        if name not in self.data:
            if default is _REQUIRED:
                raise SceneError(f"{self.key(name)} is missing: give {allowed}")
            return default
        if not valid(self.data[name]):
            raise self.bad(name, allowed)
        return self.data[name]

    def number(self, name, allowed, ok=lambda v: True, default=_REQUIRED) -> float:
        return float(self._read(name, allowed, default, lambda v: _is_number(v) and ok(v)))

    def integer(self, name, allowed, ok=lambda v: True, default=_REQUIRED) -> int:
        return int(self._read(name, allowed, default, lambda v: _is_integer(v) and ok(v)))

    def vector(self, name, allowed, ok=lambda v: True, default=_REQUIRED, length=3, integers=False) -> tuple:
        element = _is_integer if integers else _is_number

        def valid(v):
            return isinstance(v, list) and len(v) == length and all(map(element, v)) and ok(v)

        value = self._read(name, allowed, default, valid)
        return tuple(int(v) if integers else float(v) for v in value)

    def choice(self, name, options, default=_REQUIRED) -> str:
        return self._read(name, "one of " + ", ".join(map(_show, options)), default, lambda v: v in options)

    def flag(self, name, default) -> bool:
        return self._read(name, "true or false", default, lambda v: isinstance(v, bool))

    def text(self, name, default) -> str:
        return self._read(name, "a non-empty string", default, lambda v: isinstance(v, str) and v != "")

    def table(self, name, keys) -> "_Table":
        return _Table(self.data.get(name, {}), self.key(name), keys)

    def tables(self, name, keys) -> list:
        """The entries of an array of tables, [[path.name]]."""
        entries = self._read(
            name, f"one or more [[{self.key(name)}]] tables", _REQUIRED,
            lambda v: isinstance(v, list) and len(v) > 0 and all(isinstance(e, dict) for e in v),
        )  # fmt: skip
        return [_Table(entry, f"{self.key(name)}[{i}]", keys) for i, entry in enumerate(entries)]


# ---------------------------------------------------------------------------------------------
# The validated scene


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
    None for spheres; segments and bending_stiffness (EI, lattice units) None for rigid ones.
    clamp: each cylinder is a cantilever clamped to a wall at its body x1 = -l/2 end (fixed)."""

    shape: str
    diameter: float
    length: float | None
    gamma: float
    rigid: bool
    motion: str
    clamp: bool = False
    segments: int | None = None
    bending_stiffness: float | None = None
    positions: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    quaternions: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 4)))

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
    def axes(self) -> np.ndarray:
        """(n, 3) world direction of each body x axis."""
        return _body_x(self.quaternions)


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


@dataclass(frozen=True, eq=False)  # arrays inside: compare by identity
class Scene:
    """A validated scene. text: the TOML it came from; gravity: lattice units; units: the SI
    scale, or None for a scene in lattice units only."""

    name: str
    text: str
    domain: Domain
    fluid: FluidSettings
    gravity: tuple
    particles: Particles | None
    forcing: Forcing
    output: Output
    steps: int
    units: LatticeUnits | None = None
    contacts: ContactSettings = dataclasses.field(default_factory=ContactSettings)
    flow: Flow | None = None

    @classmethod
    def load(cls, path) -> "Scene":
        """Read a scene file; OSError if it cannot be read, SceneError if it is not a valid scene."""
        path = Path(path)
        return cls.from_text(path.read_text(encoding="utf-8"), name=path.stem)

    @classmethod
    def from_text(cls, text: str, name: str = "scene") -> "Scene":
        """Parse and validate scene TOML; SceneError names the first bad key."""
        return _parse(text, name)

    def lattice_config(self) -> LatticeConfig:
        """The lattice of this scene; particles need the per-cell force field of the immersed boundary."""
        faces = {f"{axis}{side}": kind for axis, kind in zip(AXES, self.domain.faces) for side in "-+"}
        return LatticeConfig(
            self.domain.shape, self.fluid.tau, self.fluid.collision, self.fluid.storage, faces=faces,
            wall_velocity=self.domain.wall_velocity, force_field=self.particles is not None,
        )  # fmt: skip

    def settling_velocity(self) -> float | None:
        """Stokes estimate of the particles' settling speed (an upper bound), None if none settle."""
        p, g = self.particles, float(np.linalg.norm(self.gravity))
        if p is None or p.motion != "free" or g == 0.0 or p.gamma == 1.0:
            return None
        return units.stokes_settling_velocity(g, p.gamma, p.volume, self.fluid.viscosity)

    def mach(self) -> float:
        """Mach estimate of the fastest motion the scene drives (0 for a fluid left at rest): the
        Stokes settling bound, or twice a held superficial velocity (a duct's peak is 1.5-2.1 U)."""
        flow = 0.0 if self.flow is None else 2.0 * self.flow.superficial_velocity
        return units.mach(max(self.settling_velocity() or 0.0, flow))

    def channel_depth(self) -> int | None:
        """W of Re_W: the narrowest wall-to-wall extent across the flow axis, None without walls."""
        if self.flow is None:
            return None
        domain = self.domain
        across = [n for k, (n, kind) in enumerate(zip(domain.shape, domain.faces)) if kind == "wall" and k != self.flow.axis]
        return min(across, default=None)

    def derived(self) -> dict:
        """Lattice parameters of the scene, plain numbers and tuples; entries that do not apply
        (no particles, no gravity, rigid particles, no SI scale) are left out. All in lattice
        units but the SI cell size dx_m [m] and time step dt_s [s]."""
        nu, g = self.fluid.viscosity, float(np.linalg.norm(self.gravity))
        out = {
            "cells": self.domain.shape,
            "cell_count": self.domain.volume,
            "faces": self.domain.faces,
            "tau": self.fluid.tau,
            "viscosity": nu,
            "collision": self.fluid.collision,
            "storage": self.fluid.storage,
            "gravity": self.gravity,
        }
        p = self.particles
        if p is not None:
            heavy = g > 0.0 and p.gamma != 1.0
            out |= {"particle_count": p.count, "diameter": p.diameter}
            if p.length is not None:
                out["length"] = p.length
            out |= {
                "gamma": p.gamma,
                "particle_volume": p.volume,
                "particle_mass": p.mass,
                "solids_fraction": units.solids_fraction(p.count, p.volume, self.domain.volume),
                "viscous_time": units.viscous_time(p.diameter, nu),
            }
            if heavy:
                out["archimedes"] = units.archimedes(g, p.gamma, p.diameter, nu)
            if not p.rigid:
                out |= {"segments": p.segments, "bending_stiffness": p.bending_stiffness}
                if heavy:
                    out["sigma"] = units.sigma(p.bending_stiffness, p.gamma, g, p.diameter)
        u = self.settling_velocity()
        if u is not None:
            out |= {"settling_velocity": u, "settling_reynolds": units.settling_reynolds(u, p.diameter, nu)}
        if self.flow is not None:
            speed = self.flow.superficial_velocity
            out |= {"flow_axis": AXES[self.flow.axis], "superficial_velocity": speed}
            if self.channel_depth() is not None:
                out["channel_reynolds"] = speed * self.channel_depth() / nu  # Re_W = U W / nu (Table 1)
            if p is not None and not p.rigid:
                out["chi"] = units.chi(p.bending_stiffness, nu, speed, p.length, p.diameter)
        out["mach"] = self.mach()
        if self.units is not None:
            out |= {"dx_m": self.units.dx, "dt_s": self.units.dt}
        return out

    def warnings(self) -> list:
        """Risky but allowed choices, one sentence each."""
        tau, notes = self.fluid.tau, []
        if tau - 0.5 < TAU_NEAR_HALF:
            notes.append(f"fluid.tau = {tau:g} is within {TAU_NEAR_HALF} of 1/2: the lattice nears its stability limit")
        if tau > TAU_HIGH:
            notes.append(
                f"fluid.tau = {tau:g} is above {TAU_HIGH:g}: BGK wall slip grows as (tau - 1/2)^2 and "
                "immersed-boundary surfaces blur; accuracy drops"
            )
        if self.mach() > MACH_LIMIT:
            notes.append(
                f"Mach estimate {self.mach():.3g} is above {MACH_LIMIT}: compressibility errors (~ Ma^2) show; "
                "slow the lattice down (smaller g, or for a fixed Ar a smaller tau or a larger d)"
            )
        if self.forcing.marker_spacing > 1.0:
            notes.append(
                f"forcing.marker_spacing = {self.forcing.marker_spacing:g} is above 1 cell: fluid leaks between markers"
            )
        if self.particles is not None and self.contacts.enabled:
            notes += _proximity_warnings(self.particles, self.domain)
        return notes


# ---------------------------------------------------------------------------------------------
# Geometry: quaternions, capsules (axis segment + radius d/2) and walls


def _dot(u, v) -> np.ndarray:
    return np.einsum("...k,...k->...", u, v)


def _body_x(quaternions) -> np.ndarray:
    """World direction of the body x axis for (n, 4) quaternions (x, y, z, w)."""
    x, y, z, w = np.asarray(quaternions, dtype=np.float64).T
    return np.stack([1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)], axis=-1)


def _quaternion_along(axis) -> np.ndarray:
    """Shortest rotation taking the body x axis onto the unit vector `axis`."""
    if axis[0] < -1.0 + 1e-12:
        return np.array([0.0, 0.0, 1.0, 0.0])  # half turn about z
    q = np.array([0.0, -axis[2], axis[1], 1.0 + axis[0]])
    return q / np.linalg.norm(q)


def _random_quaternions(rng, count) -> np.ndarray:
    """(count, 4) uniform random rotations (Shoemake 1992)."""
    u1, u2, u3 = rng.random((3, count))
    a, b = np.sqrt(1.0 - u1), np.sqrt(u1)
    u2, u3 = 2.0 * np.pi * u2, 2.0 * np.pi * u3
    return np.stack([a * np.sin(u2), a * np.cos(u2), b * np.sin(u3), b * np.cos(u3)], axis=-1)


class _Geometry:
    """Gaps between particles (their axis capsules, conservative near cylinder end caps) and to
    walls (their exact bounding boxes) in one domain. On periodic axes a pair is measured over
    the nearest image of its centres and that image's two neighbours, as long particles can
    come closest through a neighbour."""

    def __init__(self, particles: Particles, domain: Domain):
        self.radius = 0.5 * particles.diameter
        self.half_axis = 0.0 if particles.length is None else 0.5 * particles.length
        self.box = np.array(domain.shape, dtype=np.float64)
        self.periodic = domain.periodic
        steps = [(-1, 0, 1) if wrap else (0,) for wrap in self.periodic]
        self.image_shifts = np.array(list(itertools.product(*steps))) * self.box

    def half_extents(self, axes) -> np.ndarray:
        """(n, 3) half sizes of the bounding boxes of particles with unit axes (n, 3)."""
        a = np.abs(axes)
        return a * self.half_axis + self.radius * np.sqrt(np.clip(1.0 - a * a, 0.0, None))

    def gaps(self, centres, axes, other_centres, other_axes) -> np.ndarray:
        """Surface gaps (axis distance minus d) between particles (..., 3) and others (..., 3),
        broadcast against each other."""
        nearest = other_centres - centres
        nearest = nearest - self.periodic * self.box * np.round(nearest / self.box)
        distances = [self._axis_distance(nearest + shift, axes, other_axes) for shift in self.image_shifts]
        return np.min(distances, axis=0) - 2.0 * self.radius

    def _axis_distance(self, delta, axes, other_axes) -> np.ndarray:
        """Distance between the axis segments of particles whose centres differ by delta."""
        b = _dot(axes, other_axes)
        d1, e = -_dot(delta, axes), -_dot(delta, other_axes)
        parallel = 1.0 - b * b < 1e-12
        s = np.where(parallel, 0.0, (b * e - d1) / np.where(parallel, 1.0, 1.0 - b * b))
        h = self.half_axis
        s = np.clip(s, -h, h)
        t = np.clip(e + b * s, -h, h)
        s = np.clip(b * t - d1, -h, h)
        return np.linalg.norm(-delta + s[..., None] * axes - t[..., None] * other_axes, axis=-1)

    def pair_gaps(self, centres, axes) -> list:
        """(i, j, gap) for every pair i < j."""
        pairs = []
        for i in range(len(centres) - 1):
            gaps = self.gaps(centres[i], axes[i], centres[i + 1 :], axes[i + 1 :])
            pairs += [(i, j, float(gap)) for j, gap in enumerate(gaps, start=i + 1)]
        return pairs

    def clamp_gaps(self, centres, axes) -> np.ndarray:
        """(n, 6) distance from each cylinder's end centre at body x1 = -l/2 to each face in FACES
        order; inf on periodic axes and for faces the cylinder does not point away from."""
        end = centres - self.half_axis * axes
        gaps = np.stack([end, self.box - end], axis=-1).reshape(len(centres), 6)
        away = np.stack([axes, -axes], axis=-1).reshape(len(centres), 6)  # axis along each inward normal
        gaps[:, np.repeat(self.periodic, 2)] = np.inf
        gaps[away <= 0.0] = np.inf
        return gaps

    def wall_gaps(self, centres, axes) -> np.ndarray:
        """(n, 6) gap to each face in FACES order; inf on periodic axes."""
        half = self.half_extents(axes)
        gaps = np.stack([centres - half, self.box - centres - half], axis=-1).reshape(len(centres), 6)
        gaps[:, np.repeat(self.periodic, 2)] = np.inf
        return gaps


def _proximity_warnings(particles: Particles, domain: Domain) -> list:
    geometry, notes = _Geometry(particles, domain), []
    close = [(gap, i, j) for i, j, gap in geometry.pair_gaps(particles.positions, particles.axes) if gap < NEAR]
    if close:
        gap, i, j = min(close)
        notes.append(
            f"{len(close)} particle pair(s) closer than {NEAR:g} cell (closest: particles {i} and {j}, "
            f"{gap:.3g} cells apart): contact forces act from the first step"
        )
    walls = geometry.wall_gaps(particles.positions, particles.axes)
    if particles.clamp:  # a clamped end touches its wall by design
        clamped = np.argmin(geometry.clamp_gaps(particles.positions, particles.axes), axis=1)
        walls[np.arange(particles.count), clamped] = np.inf
    near_wall = np.flatnonzero(walls.min(axis=1) < NEAR)
    if near_wall.size:
        i, face = np.unravel_index(np.argmin(walls), walls.shape)
        notes.append(
            f"{near_wall.size} particle(s) closer than {NEAR:g} cell to a wall (closest: particle {i}, "
            f"{walls[i, face]:.3g} cells from the {FACES[face]} wall): contact forces act from the first step"
        )
    return notes


# ---------------------------------------------------------------------------------------------
# Sections


def _parse(text: str, name: str) -> Scene:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"not valid TOML: {err}") from None
    for section in data:
        if section not in SECTIONS:
            allowed = ", ".join(f"[{s}]" for s in SECTIONS)
            raise SceneError(f"unknown section [{section}]; allowed sections: {allowed}")
    tables = {section: _Table(data.get(section, {}), section, keys) for section, keys in SECTIONS.items()}
    fluid = _read_fluid(tables["fluid"])
    forcing = _read_forcing(tables["forcing"])
    body = _read_body(tables["particles"]) if "particles" in data else None
    domain = _read_domain(tables["domain"], body)
    scale = _read_units(tables["units"], body, fluid.tau) if "units" in data else None
    gravity = _read_gravity(tables["gravity"], tables["groups"], body, fluid.viscosity, scale)
    flow = _read_flow(tables["flow"], domain) if "flow" in data else None
    particles = None
    if body is not None:
        segments, stiffness = _read_stiffness(tables["particles"], tables["groups"], body, gravity, flow, fluid.viscosity)
        body = dataclasses.replace(body, segments=segments, bending_stiffness=stiffness)
        positions, quaternions = _read_poses(tables["particles"], body, domain, max(NEAR, forcing.marker_spacing))
        particles = dataclasses.replace(body, positions=positions, quaternions=quaternions)
    else:
        for group in ("sigma", "chi"):
            if group in tables["groups"]:
                raise SceneError(f"groups.{group} is given but there is no [particles] section to bend")
    steps = tables["run"].integer("steps", "a whole number >= 1", lambda v: v >= 1)
    return Scene(
        name=name, text=text, domain=domain, fluid=fluid, gravity=gravity, particles=particles, forcing=forcing,
        output=_read_output(tables["output"]), steps=steps, units=scale, contacts=_read_contacts(tables["contacts"]),
        flow=flow,
    )  # fmt: skip


def _read_fluid(t: _Table) -> FluidSettings:
    return FluidSettings(
        tau=t.number("tau", "a number > 0.5 (the viscosity (tau - 1/2)/3 must be positive)", lambda v: v > 0.5),
        collision=t.choice("collision", COLLISIONS, default="trt"),
        storage=t.choice("storage", tuple(STORAGE_DTYPES), default="fp32"),
    )


def _read_forcing(t: _Table) -> Forcing:
    low, high = MARKER_SPACING_RANGE
    return Forcing(
        iterations=t.integer("iterations", "a whole number >= 1", lambda v: v >= 1, default=Forcing.iterations),
        marker_spacing=t.number(
            "marker_spacing", f"a number of cells from {low:g} to {high:g}", lambda v: low <= v <= high,
            default=Forcing.marker_spacing,
        ),  # fmt: skip
        kernel=t.choice("kernel", KERNELS, default=Forcing.kernel),
    )


def _read_contacts(t: _Table) -> ContactSettings:
    d, cells = ContactSettings(), "a number of cells > 0"
    c = ContactSettings(
        enabled=t.flag("enabled", default=d.enabled),
        k=t.number("k", "a number > 0", _positive, default=d.k),
        delta0=t.number("delta0", cells, _positive, default=d.delta0),
        lam=t.number("lam", cells, _positive, default=d.lam),
        kn=t.number("kn", "a number >= 0", lambda v: v >= 0, default=d.kn),
        delta_d=t.number("delta_d", cells, _positive, default=d.delta_d),
        delta_sat=t.number("delta_sat", cells, _positive, default=d.delta_sat),
        kt=t.number("kt", "a number >= 0", lambda v: v >= 0, default=d.kt),
    )
    # Both ranges lie inside the lubrication range; name the key given, else delta_d.
    for name, below, ok in (("delta0", "<=", c.delta0 <= c.delta_d), ("delta_sat", "<", c.delta_sat < c.delta_d)):
        if not ok:
            if name in t:
                raise t.bad(name, f"{cells} and {below} contacts.delta_d = {c.delta_d:g}")
            above = ">=" if below == "<=" else ">"
            raise t.bad("delta_d", f"{above} contacts.{name} = {getattr(c, name):g} (its default)")
    return c


def _read_flow(t: _Table, domain: Domain) -> Flow:
    speed = t.number("superficial_velocity", "a number > 0 (lattice units)", _positive)
    periodic = [axis for axis, kind in zip(AXES, domain.faces) if kind == "periodic"]
    if not periodic:
        raise SceneError(
            f"flow.superficial_velocity = {speed:g} needs a periodic axis to drive the flow along, but every axis "
            'of domain.faces is a wall; make the flow axis periodic, e.g. domain.faces = {x = "periodic", ...}'
        )
    if "axis" in t:
        axis = t.data["axis"]
        if axis not in periodic:
            raise t.bad("axis", f"a periodic axis of domain.faces ({', '.join(map(_show, periodic))} here)")
    elif len(periodic) == 1:
        axis = periodic[0]
    else:
        raise SceneError(f"flow.axis is missing: the domain is periodic along {', '.join(periodic)}; name the flow's axis")
    return Flow(superficial_velocity=speed, axis=AXES.index(axis))


def _read_output(t: _Table) -> Output:
    interval = t.integer("interval", "a whole number of steps >= 1", lambda v: v >= 1, default=Output.interval)
    checkpoint = t.integer(
        "checkpoint", f"0 or a whole multiple of output.interval = {interval}",
        lambda v: v >= 0 and v % interval == 0, default=10 * interval,
    )  # fmt: skip
    return Output(interval=interval, dir=t.text("dir", default=Output.dir), checkpoint=checkpoint)


def _read_body(t: _Table) -> Particles:
    """Shape and material; stiffness and poses come once gravity and the domain are known."""
    shape = t.choice("shape", SHAPES)
    diameter = t.number("diameter", "a number of cells > 0", _positive)
    length = None
    if shape == "cylinder":
        length = diameter * t.number("aspect", "a number > 0 (length over diameter)", _positive)
    elif "aspect" in t:
        raise SceneError(f'particles.aspect is for cylinders, but particles.shape = "{shape}"')
    rigid = t.flag("rigid", default=True)
    if shape == "sphere" and not rigid:
        raise SceneError('particles.rigid = false is not allowed for particles.shape = "sphere": only cylinders bend')
    clamp = t.flag("clamp", default=False)
    motion = t.choice("motion", MOTIONS, default="fixed" if clamp else "free")
    if clamp and shape != "cylinder":
        raise SceneError(f'particles.clamp = true is for cylinders, but particles.shape = "{shape}"')
    if clamp and rigid:
        raise SceneError(
            "particles.clamp = true needs particles.rigid = false: a clamped cylinder is a cantilever that bends; "
            'a rigid one held in place is particles.motion = "fixed"'
        )
    if clamp and motion != "fixed":
        raise SceneError(
            f'particles.motion = "{motion}" is not allowed with particles.clamp = true: a clamped cylinder is fixed '
            'at its wall; leave particles.motion out or set it to "fixed"'
        )
    return Particles(
        shape=shape, diameter=diameter, length=length,
        gamma=t.number("gamma", "a number > 0 (particle over fluid density)", _positive, default=1.0),
        rigid=rigid, motion=motion, clamp=clamp,
    )  # fmt: skip


def _read_domain(t: _Table, body: Particles | None) -> Domain:
    if ("size" in t) == ("size_d" in t):
        raise SceneError("give exactly one of domain.size (cells) or domain.size_d (particle diameters)")
    if "size" in t:
        key, cells = "size", t.vector("size", "three whole numbers of cells [nx, ny, nz]", integers=True)
    else:
        if body is None:
            raise SceneError("domain.size_d counts particle diameters, but there is no [particles]; give domain.size")
        key = "size_d"
        exact = [n * body.diameter for n in t.vector("size_d", "three numbers of particle diameters [nx, ny, nz]")]
        if any(abs(n - round(n)) > 1e-9 for n in exact):
            allowed = f"whole cells once multiplied by particles.diameter = {body.diameter:g}"
            raise t.bad(key, allowed, f" (it gives {_show(exact)})")
        cells = tuple(round(n) for n in exact)
    note = "" if key == "size" else f" (it gives {_show(list(cells))} cells)"
    if min(cells) <= 0:
        raise t.bad(key, "positive along every axis", note)
    if min(cells) < 3:
        raise t.bad(key, "at least 3 cells along every axis (the lattice needs 3)", note)
    faces = t.table("faces", tuple(AXES))
    kinds = tuple(faces.choice(axis, FACE_KINDS, default="wall") for axis in AXES)
    moving = t.table("wall_velocity", FACES)
    walls = [f for f in FACES if kinds[AXES.index(f[0])] == "wall"]
    wall_velocity = {}
    for face in FACES:
        if face in moving:
            normal = AXES.index(face[0])
            allowed = f"three numbers with a zero {face[0]} component, on a wall face ({', '.join(walls) or 'none here'})"
            wall_velocity[face] = moving.vector(face, allowed, lambda v, n=normal, f=face: f in walls and v[n] == 0.0)
    return Domain(cells, kinds, wall_velocity)


def _read_units(t: _Table, body: Particles | None, tau: float) -> LatticeUnits:
    if body is None:
        raise SceneError("[units] maps units.diameter onto particles.diameter cells, but there is no [particles]")
    return LatticeUnits.from_si(
        nu=t.number("viscosity", "a kinematic viscosity > 0 in m^2/s", _positive),
        rho=t.number("density", "a density > 0 in kg/m^3", _positive),
        length=t.number("diameter", "a particle diameter > 0 in m", _positive),
        cells=body.diameter,
        tau=tau,
    )


def _read_gravity(t: _Table, groups: _Table, body: Particles | None, nu: float, scale) -> tuple:
    given = [table.key(k) for table, k in ((t, "g"), (t, "g_si"), (groups, "Ar")) if k in table]
    if len(given) > 1:
        twice = " and ".join(given)
        raise SceneError(f"gravity is given twice ({twice}); give one of gravity.g, gravity.g_si, groups.Ar")
    if "g" in t:
        return t.vector("g", "three numbers [gx, gy, gz] in lattice units")
    if "g_si" in t:
        if scale is None:
            raise SceneError("gravity.g_si is in m/s^2 and needs the SI scale of a [units] section")
        g_si = np.array(t.vector("g_si", "three numbers [gx, gy, gz] in m/s^2"))
        return tuple(float(v) for v in scale.to_lattice(g_si, "acceleration"))
    if "Ar" in groups:
        ar = groups.number("Ar", "a number > 0", _positive)
        if body is None:
            raise SceneError("groups.Ar needs a [particles] section: Ar = (gamma - 1) g d^3 / nu^2")
        if body.gamma <= 1.0:
            raise SceneError(
                f"groups.Ar needs particles.gamma > 1 (Ar = (gamma - 1) g d^3 / nu^2 with g > 0), "
                f"but particles.gamma = {body.gamma:g}; give gravity.g instead"
            )
        return (0.0, 0.0, -units.gravity_for_archimedes(ar, body.gamma, body.diameter, nu))
    return (0.0, 0.0, 0.0)


def _read_stiffness(t: _Table, groups: _Table, body: Particles, gravity, flow: Flow | None, nu: float) -> tuple:
    """(segments, EI) of flexible particles; (None, None) for rigid ones."""
    sources = ((groups, "sigma"), (groups, "chi"), (t, "bending_stiffness"))
    given = [table.key(k) for table, k in (*sources, (t, "segments")) if k in table]
    if body.rigid:
        if given:
            raise SceneError(
                f"{given[0]} given but particles.rigid = true: a rigid particle does not bend; "
                f"set particles.rigid = false or remove {given[0]}"
            )
        return None, None
    if sum(k in table for table, k in sources) != 1:
        raise SceneError(
            "particles.rigid = false needs exactly one of groups.sigma or particles.bending_stiffness "
            "(or groups.chi in a [flow])"
        )
    most = int(body.length // MIN_SEGMENT_LENGTH)
    segments = t.integer("segments", "a whole number >= 3", lambda v: v >= 3, default=min(DEFAULT_SEGMENTS, most))
    if body.length / segments < MIN_SEGMENT_LENGTH:
        raise SceneError(
            f"particles.segments = {segments} makes segments {body.length / segments:.3g} cells long "
            f"(l = {body.length:g}); each needs at least {MIN_SEGMENT_LENGTH:g} cells to hold enough markers "
            f"(Derksen 2020 §5.1): use at most {most} segments or a larger particles.diameter"
        )
    if "bending_stiffness" in t:
        return segments, t.number("bending_stiffness", "a number > 0 (EI, lattice units)", _positive)
    if "chi" in groups:
        flexibility = groups.number("chi", "a number > 0", _positive)
        if flow is None:
            raise SceneError("groups.chi = rho nu U l^2 d / EI needs the superficial velocity U of a [flow] section")
        # chi = rho nu U l^2 d / EI is its own inverse in (chi, EI)
        return segments, units.chi(flexibility, nu, flow.superficial_velocity, body.length, body.diameter)
    flexibility = groups.number("sigma", "a number > 0", _positive)
    g = float(np.linalg.norm(gravity))
    if g == 0.0 or body.gamma <= 1.0:
        raise SceneError(
            "groups.sigma = EI / (rho (gamma - 1) g d^5) needs gravity and particles.gamma > 1; "
            "give particles.bending_stiffness instead"
        )
    return segments, units.bending_stiffness_for_sigma(flexibility, body.gamma, g, body.diameter)


def _read_poses(t: _Table, body: Particles, domain: Domain, clearance: float) -> tuple:
    if ("list" in t) == ("count" in t):
        raise SceneError("place the particles with exactly one of particles.count (random) or [[particles.list]]")
    if "count" in t:
        if body.clamp:
            raise SceneError(
                "particles.clamp = true needs [[particles.list]] poses (each clamped end at a wall), "
                "not random placement with particles.count"
            )
        t.choice("placement", PLACEMENTS, default="random")
        return _random_poses(
            t.integer("count", "a whole number >= 1", lambda v: v >= 1),
            t.integer("seed", "a whole number >= 0", lambda v: v >= 0, default=0),
            body, domain, clearance,
        )  # fmt: skip
    for key in ("placement", "seed"):
        if key in t:
            raise SceneError(f"{t.key(key)} is for random placement with particles.count, not for [[particles.list]]")
    entries = t.tables("list", LIST_ENTRY_KEYS)
    positions = np.array([e.vector("position", "three numbers [x, y, z] in cells") for e in entries])
    quaternions = np.array([_read_orientation(e) for e in entries])
    _check_listed_poses(entries, body, domain, positions, _body_x(quaternions))
    if body.clamp:
        _check_clamps(entries, body, domain, positions, _body_x(quaternions))
    return positions, quaternions


def _read_orientation(e: _Table) -> np.ndarray:
    if "orientation" in e and "axis" in e:
        raise SceneError(f"give {e.key('orientation')} or {e.key('axis')}, not both")
    if "axis" in e:
        axis = np.array(e.vector("axis", "three numbers, not all zero", any))
        return _quaternion_along(axis / np.linalg.norm(axis))
    q = np.array(
        e.vector(
            "orientation", "a unit quaternion [x, y, z, w]", lambda v: abs(math.hypot(*v) - 1.0) < 1e-3,
            default=(0.0, 0.0, 0.0, 1.0), length=4,
        )  # fmt: skip
    )
    return q / np.linalg.norm(q)


def _check_listed_poses(entries, body, domain, positions, axes):
    geometry = _Geometry(body, domain)
    half = geometry.half_extents(axes)
    for entry, centre, half_size in zip(entries, positions, half):
        for k, axis in enumerate(AXES):
            n = domain.shape[k]
            if domain.periodic[k] and not 0.0 <= centre[k] < n:
                raise entry.bad("position", f"inside the domain: on the periodic {axis} axis 0 <= {axis} < {n}")
            if domain.periodic[k] and 2.0 * half_size[k] >= n:
                raise SceneError(
                    f"{entry.path} spans {2.0 * half_size[k]:.4g} cells along the periodic {axis} axis of {n} cells "
                    "and touches its own periodic image; lengthen the domain or turn the particle"
                )
            low, high = centre[k] - half_size[k], centre[k] + half_size[k]
            if not domain.periodic[k] and (low < -ROUND_OFF or high > n + ROUND_OFF):
                span = f" (the {body.shape} spans {axis} = {low:.4g}..{high:.4g})"
                raise entry.bad("position", f"inside the domain, 0..{n} along {axis}", span)
    for i, j, gap in geometry.pair_gaps(positions, axes):
        if gap < 0.0:
            apart = "their axes come" if body.length is not None else "their centres are"
            raise SceneError(
                f"{entries[i].path} and {entries[j].path} overlap: {apart} {gap + body.diameter:.4g} cells apart, "
                f"less than particles.diameter = {body.diameter:g}"
            )


def _check_clamps(entries, body, domain, positions, axes):
    gaps = _Geometry(body, domain).clamp_gaps(positions, axes)
    for entry, centre, axis, gap in zip(entries, positions, axes, gaps):
        face = int(np.argmin(gap))
        if gap[face] > CLAMP_REACH:
            end = _show([round(v, 4) for v in centre - 0.5 * body.length * axis])
            where = (
                f"{gap[face]:.4g} cells from the {FACES[face]} wall" if np.isfinite(gap[face])
                else "not facing any wall"
            )  # fmt: skip
            raise SceneError(
                f"particles.clamp = true is not allowed for {entry.path}: its clamped end (body x1 = -l/2, "
                f"centre {end}) is {where}; a clamped end must lie within {CLAMP_REACH:g} cell of a wall, "
                "the cylinder pointing away from it"
            )


def _random_poses(count, seed, body, domain, clearance) -> tuple:
    """Random sequential placement: each particle gets PLACEMENT_TRIES random poses, drawn in
    batches so one numpy call tests a batch against every particle placed so far."""
    geometry, rng = _Geometry(body, domain), np.random.default_rng(seed)
    box, walled = geometry.box, ~domain.periodic
    positions, quaternions, axes = np.empty((count, 3)), np.empty((count, 4)), np.empty((count, 3))
    for i in range(count):
        for _ in range(PLACEMENT_TRIES // PLACEMENT_BATCH):
            q = _random_quaternions(rng, PLACEMENT_BATCH)
            a = _body_x(q)
            half = geometry.half_extents(a) + clearance
            low, high = np.where(walled, half, 0.0), np.where(walled, box - half, box)
            free = np.all(low <= high, axis=1) & np.all(walled | (2.0 * half <= box), axis=1)  # clear of own image
            centres = low + rng.random((PLACEMENT_BATCH, 3)) * (high - low)
            if i > 0:
                gaps = geometry.gaps(centres[:, None], a[:, None], positions[None, :i], axes[None, :i])
                free &= gaps.min(axis=1) >= clearance
            if free.any():
                k = np.argmax(free)
                positions[i], quaternions[i], axes[i] = centres[k], q[k], a[k]
                break
        else:
            fraction = units.solids_fraction(i, body.volume, domain.volume)
            raise SceneError(
                f"particles.count = {count} is not allowed here: after {i} particles (solids fraction {fraction:.3g}) "
                f"{PLACEMENT_TRIES} random tries found no room for the next one, {clearance:g} cell(s) clear of "
                "walls and particles; enlarge the domain or lower particles.count"
            )
    return positions, quaternions
