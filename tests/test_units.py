"""Dimensionless groups and the SI <-> lattice map against numbers worked out by hand."""

import math

import numpy as np
import pytest

from warpfib import units
from warpfib.units import LatticeUnits


def test_viscosity_and_tau_are_inverse():
    assert units.viscosity(0.8) == pytest.approx(0.1)
    assert units.tau_for_viscosity(1.0 / 6.0) == pytest.approx(1.0)
    assert units.tau_for_viscosity(units.viscosity(0.613)) == pytest.approx(0.613)


def test_mach_is_speed_over_lattice_sound_speed():
    assert units.mach(0.1) == pytest.approx(0.1 * math.sqrt(3.0))


def test_archimedes_and_gravity_by_hand():
    # 0.25 * 1e-4 * 12^3 / 0.1^2 = 2.5e-5 * 1728 / 0.01 = 4.32
    assert units.archimedes(1e-4, 1.25, 12, 0.1) == pytest.approx(4.32)
    # The paper's settling case at tau = 0.75 (nu = 1/12): g = 4.15 / 144 / (0.25 * 1728) = 4.15 / 62208
    assert units.gravity_for_archimedes(4.15, 1.25, 12, 1.0 / 12.0) == pytest.approx(6.6711677e-5)


def test_sigma_uses_d_to_the_fifth():
    # 1000 / (0.25 * 1e-4 * 10^5) = 1000 / 2.5 = 400; with d^2 it would be 4e8
    assert units.sigma(1000.0, 1.25, 1e-4, 10.0) == pytest.approx(400.0)
    assert units.bending_stiffness_for_sigma(400.0, 1.25, 1e-4, 10.0) == pytest.approx(1000.0)


def test_chi_by_hand():
    # 1 * 0.1 * 0.01 * 40^2 * 10 / 1600 = 0.01
    assert units.chi(1600.0, 0.1, 0.01, 40.0, 10.0) == pytest.approx(0.01)


def test_reynolds_shields_solids_fraction_by_hand():
    assert units.impeller_reynolds(0.01, 10.0, 0.1) == pytest.approx(10.0)
    assert units.shields(0.01, 10.0, 1e-3, 2.0, 1.0) == pytest.approx(10.0)  # 1e-4 * 100 / 1e-3
    assert units.settling_reynolds(0.005, 12.0, 0.1) == pytest.approx(0.6)
    assert units.solids_fraction(411, 1000.0, 4e6) == pytest.approx(0.10275)
    assert units.viscous_time(12.0, 0.1) == pytest.approx(1440.0)


def test_paper_tank_numbers_give_its_archimedes_number():
    # Table 1 and §4: N = 1/4000, D = 170, Re = 87, theta = 9.08, d = 12, gamma = 1.25 -> Ar = 4.15
    n, diameter = 1.0 / 4000.0, 170.0
    nu = n * diameter**2 / 87.0
    g = n**2 * diameter**2 / (9.08 * 0.25 * 12.0)
    assert units.impeller_reynolds(n, diameter, nu) == pytest.approx(87.0)
    assert units.shields(n, diameter, g, 1.25, 12.0) == pytest.approx(9.08)
    assert units.archimedes(g, 1.25, 12.0, nu) == pytest.approx(4.15, abs=0.01)


def test_stokes_settling_velocity_of_a_sphere_by_hand():
    # d = 2: (gamma - 1) g d^2 / (18 nu) = 1 * 0.01 * 4 / 1.8
    assert units.stokes_settling_velocity(0.01, 2.0, math.pi * 8.0 / 6.0, 0.1) == pytest.approx(0.04 / 1.8)
    # a light particle rises as fast as a heavy one sinks
    assert units.stokes_settling_velocity(0.01, 0.0, math.pi * 8.0 / 6.0, 0.1) == pytest.approx(0.04 / 1.8)


def test_lattice_units_from_si_by_hand():
    # water, 1 mm over 10 cells, tau = 0.8: dx = 1e-4 m, nu = 0.1 -> dt = 0.1 * 1e-8 / 1e-6 = 1e-3 s
    scale = LatticeUnits.from_si(nu=1e-6, rho=1000.0, length=1e-3, cells=10, tau=0.8)
    assert scale.dx == pytest.approx(1e-4)
    assert scale.dt == pytest.approx(1e-3)
    assert scale.scale("velocity") == pytest.approx(0.1)  # m/s per lattice unit
    assert scale.scale("acceleration") == pytest.approx(100.0)
    assert scale.scale("force") == pytest.approx(1e-7)  # 1000 * 1e-16 / 1e-6 N
    assert scale.scale("mass") == pytest.approx(1e-9)
    assert scale.to_si(0.1, "viscosity") == pytest.approx(1e-6)  # the lattice viscosity is the liquid's
    assert scale.to_lattice(9.81, "acceleration") == pytest.approx(0.0981)
    assert scale.to_si(7, "length") == pytest.approx(7e-4)
    assert scale.to_si(250, "time") == pytest.approx(0.25)


@pytest.mark.parametrize("quantity", sorted(units.DIMENSIONS))
def test_si_lattice_round_trip(quantity):
    scale = LatticeUnits.from_si(nu=1.3e-5, rho=870.0, length=2.5e-3, cells=12, tau=0.71)
    values = np.array([1e-3, 0.5, 42.0])
    np.testing.assert_allclose(scale.to_lattice(scale.to_si(values, quantity), quantity), values, rtol=1e-12)


def test_unknown_quantity_names_the_known_ones():
    with pytest.raises(ValueError, match="pressure.*velocity"):
        LatticeUnits(1.0, 1.0, 1.0).scale("pressure")
