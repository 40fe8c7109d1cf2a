"""Dimensionless groups of Derksen (2020, §2 and Table 1) and the SI <-> lattice unit map.

Lattice units: grid spacing Δ = 1, time step Δt = 1, fluid density ρ = 1. The group functions
hold in any consistent unit system (ρ is an argument where it appears) and accept numpy arrays.
"""

import math
from dataclasses import dataclass

SOUND_SPEED = 1.0 / math.sqrt(3.0)  # c_s of the D3Q19 lattice


def viscosity(tau):
    """Kinematic viscosity ν = (τ − 1/2)/3 of the lattice fluid."""
    return (tau - 0.5) / 3.0


def tau_for_viscosity(nu):
    """Relaxation time τ = 3ν + 1/2 that gives the lattice viscosity ν."""
    return 3.0 * nu + 0.5


def mach(speed):
    """Mach number u / c_s = u √3 of a lattice speed."""
    return speed / SOUND_SPEED


def archimedes(g, gamma, d, nu):
    """Archimedes number Ar = (γ − 1) g d³ / ν²."""
    return (gamma - 1.0) * g * d**3 / nu**2


def gravity_for_archimedes(ar, gamma, d, nu):
    """The gravitational acceleration that gives Archimedes number Ar: g = Ar ν² / ((γ − 1) d³)."""
    return ar * nu**2 / ((gamma - 1.0) * d**3)


def sigma(ei, gamma, g, d, rho=1.0):
    """Gravity-based flexibility σ = EI / (ρ (γ − 1) g d⁵).

    The paper prints d² in §2 and Table 1 but d⁵ in §3.2. Only d⁵ makes σ dimensionless: EI is
    a force times a length squared, [kg m³ s⁻²], and ρ g d⁵ is [kg m⁻³][m s⁻²][m⁵] = [kg m³ s⁻²],
    while ρ g d² would leave m⁻³ over. With EI in lattice units, d is in cells.
    """
    return ei / (rho * (gamma - 1.0) * g * d**5)


def bending_stiffness_for_sigma(sigma_value, gamma, g, d, rho=1.0):
    """The bending stiffness that gives flexibility σ: EI = σ ρ (γ − 1) g d⁵ (see `sigma` for d⁵)."""
    return sigma_value * rho * (gamma - 1.0) * g * d**5


def chi(ei, nu, u, length, d, rho=1.0):
    """Flow-based flexibility χ = ρ ν U ℓ² d / EI, U the superficial velocity (micro channel)."""
    return rho * nu * u * length**2 * d / ei


def impeller_reynolds(n, diameter, nu):
    """Impeller Reynolds number Re = N D² / ν (N revolutions per unit time, D impeller diameter)."""
    return n * diameter**2 / nu


def shields(n, diameter, g, gamma, d):
    """Shields number θ = N² D² / (g (γ − 1) d): agitation against net gravity."""
    return n**2 * diameter**2 / (g * (gamma - 1.0) * d)


def tip_speed(n, diameter):
    """Blade-tip speed π N D of an impeller of diameter D at N revolutions per unit time."""
    return math.pi * n * diameter


def power_number(torque, n, diameter, rho=1.0):
    """Power number Po = 2π N Γ / (ρ N³ D⁵) of the torque Γ that turns the impeller at speed N."""
    return 2.0 * math.pi * n * torque / (rho * n**3 * diameter**5)


@dataclass(frozen=True)
class TankLattice:
    """Lattice values of a stirred tank: impeller diameter D (cells), kinematic viscosity ν,
    relaxation time τ and the gravity g that net-gravity groups need."""

    diameter: float
    viscosity: float
    tau: float
    gravity: float


def tank_lattice(re, theta, ar, gamma, d, steps_per_revolution) -> TankLattice:
    """The lattice values that give a tank the paper's groups at particle diameter d cells and
    N = 1 / steps_per_revolution (Derksen 2020, §4 and Table 1).

    Ar θ = N² D² d² / ν², so D = Re d / √(Ar θ) whatever N; then ν = N D² / Re and
    g = Ar ν² / ((γ − 1) d³). At Re = 87, θ = 9.08, Ar = 4.15 this is D = 14.17 d.
    """
    diameter = re * d / math.sqrt(ar * theta)
    nu = diameter**2 / (steps_per_revolution * re)
    return TankLattice(diameter, nu, tau_for_viscosity(nu), gravity_for_archimedes(ar, gamma, d, nu))


def particle_count(fraction, volume, particle_volume) -> int:
    """Whole number of particles n closest to a solids fraction φ = n V_p / V."""
    return round(fraction * volume / particle_volume)


def settling_reynolds(u, d, nu):
    """Settling Reynolds number Re_s = u d / ν."""
    return u * d / nu


def solids_fraction(count, particle_volume, volume):
    """Solids volume fraction φ = n V_p / V."""
    return count * particle_volume / volume


def viscous_time(d, nu):
    """d² / ν: a settling particle takes up its steady shape within about this time (§5.1)."""
    return d**2 / nu


def stokes_settling_velocity(g, gamma, volume, nu):
    """Stokes settling velocity of the sphere of the same volume: |γ − 1| g V = 3π ρ ν d_e u.

    An upper estimate, for Mach warnings: among bodies of one volume the sphere has the least
    Stokes drag, and walls and finite-Re inertia only add drag. For the paper's cylinder
    (ℓ/d = 4, Ar = 4.15) it gives Re_s = u d / ν ≈ 0.76.
    """
    d_equivalent = (6.0 * volume / math.pi) ** (1.0 / 3.0)
    return abs(gamma - 1.0) * g * volume / (3.0 * math.pi * nu * d_equivalent)


# Exponents of (mass, length, time) of the quantities LatticeUnits converts.
DIMENSIONS = {
    "length": (0, 1, 0),
    "time": (0, 0, 1),
    "mass": (1, 0, 0),
    "density": (1, -3, 0),
    "velocity": (0, 1, -1),
    "acceleration": (0, 1, -2),
    "viscosity": (0, 2, -1),
    "force": (1, 1, -2),
    "torque": (1, 2, -2),
    "bending_stiffness": (1, 3, -2),
}


@dataclass(frozen=True)
class LatticeUnits:
    """The SI size of the lattice units: dx [m] per cell, dt [s] per step, fluid density [kg/m³].

    A lattice value times `scale(quantity)` is the SI value; the mass unit is density · dx³.
    """

    dx: float
    dt: float
    density: float

    @classmethod
    def from_si(cls, nu, rho, length, cells, tau):
        """Map an SI length [m] onto `cells` cells for a liquid of viscosity nu [m²/s], density
        rho [kg/m³], at relaxation time tau: dx = length / cells, dt = (τ − 1/2)/3 · dx² / ν."""
        dx = length / cells
        return cls(dx=dx, dt=viscosity(tau) * dx**2 / nu, density=rho)

    def scale(self, quantity: str) -> float:
        """SI value of one lattice unit of `quantity` (a key of DIMENSIONS)."""
        if quantity not in DIMENSIONS:
            raise ValueError(f"quantity {quantity!r} is not known; choose one of {', '.join(DIMENSIONS)}")
        mass, length, time = DIMENSIONS[quantity]
        return (self.density * self.dx**3) ** mass * self.dx**length * self.dt**time

    def to_si(self, value, quantity: str):
        return value * self.scale(quantity)

    def to_lattice(self, value, quantity: str):
        return value / self.scale(quantity)
