"""The lattice against analytic flows and conservation laws (tiny grids, CPU-friendly)."""

import numpy as np
import pytest

from warpfib.fluid import LatticeConfig, Fluid

Z_WALLS = {"z-": "wall", "z+": "wall"}


def run_to_steady(fluid, tol=1e-7, chunk=200, max_steps=40_000):
    """Advance until the velocity changes by less than tol (relative) over one chunk."""
    prev = fluid.velocity()
    while fluid.steps < max_steps:
        fluid.advance(chunk)
        u = fluid.velocity()
        if np.abs(u - prev).max() <= tol * np.abs(u).max():
            return u
        prev = u
    raise AssertionError(f"no steady state within {max_steps} steps")


def poiseuille(device, tau, collision="trt", storage="fp32", height=10, umax=0.05):
    """Body-force channel between walls at z = 0 and z = H (nodes at k + 1/2)."""
    nu = (tau - 0.5) / 3.0
    g = 8.0 * nu * umax / height**2
    cfg = LatticeConfig((3, 3, height), tau, collision, storage, faces=Z_WALLS, body_force=(g, 0.0, 0.0))
    fluid = Fluid(cfg, device)
    fluid.set_equilibrium()
    u = run_to_steady(fluid)
    z = np.arange(height) + 0.5
    exact = g / (2.0 * nu) * z * (height - z)
    return u[1, 1, :, 0], exact, g, nu


@pytest.mark.parametrize("tau", [0.6, 1.5])
def test_poiseuille_trt_matches_parabola(device, tau):
    ux, exact, _, _ = poiseuille(device, tau)
    assert np.abs(ux - exact).max() < 0.01 * exact.max()


@pytest.mark.parametrize("tau", [0.6, 1.5])
def test_poiseuille_bgk_error_is_the_known_wall_slip(device, tau):
    """BGK with bounce-back puts the wall off mid-link: a uniform slip g (16 L - 3) / (24 nu), L = (tau - 1/2)^2.

    (Ginzburg & d'Humieres 2003.) The measured profile must be the parabola plus that slip,
    so the BGK error is both reported and bounded: about 1 % at tau = 0.6, 4 % at tau = 1.5.
    """
    ux, exact, g, nu = poiseuille(device, tau, collision="bgk")
    slip = g * (16.0 * (tau - 0.5) ** 2 - 3.0) / (24.0 * nu)
    error = np.abs(ux - exact).max() / exact.max()
    print(f"BGK Poiseuille error at tau={tau}: {error:.4f}")
    assert 0.005 < error < 0.05
    assert np.abs(ux - (exact + slip)).max() < 0.005 * exact.max()


def test_fp16_storage_poiseuille_within_two_percent_of_fp32(device):
    ux32, exact, _, _ = poiseuille(device, 0.8)
    ux16, _, _, _ = poiseuille(device, 0.8, storage="fp16")
    print(f"fp16 profile vs fp32: max difference {np.abs(ux16 - ux32).max() / ux32.max():.4f} of u_max")
    assert np.abs(ux16 - ux32).max() < 0.02 * ux32.max()


@pytest.mark.parametrize("rho", [1.0, 1.25])
def test_couette_moving_wall_gives_linear_profile(device, rho):
    """The moving wall's momentum term carries the fluid's density: at rho = 1.25 a term
    written for rho = 1 would move the fluid as a wall of speed U / rho (20 % off)."""
    height, U = 8, 0.04
    cfg = LatticeConfig((3, 3, height), 0.9, faces=Z_WALLS, wall_velocity={"z+": (U, 0.0, 0.0)})
    fluid = Fluid(cfg, device)
    fluid.set_equilibrium(rho)
    ux = run_to_steady(fluid)[1, 1, :, 0]
    exact = U * (np.arange(height) + 0.5) / height
    assert np.abs(ux - exact).max() < 1e-3 * U


@pytest.mark.parametrize("tau", [0.6, 0.8])
def test_taylor_green_decay_rate_is_viscous(device, tau):
    n, u0 = 32, 0.02
    k = 2.0 * np.pi / n
    x = np.arange(n)
    X, Y = np.meshgrid(x, x, indexing="ij")
    u = np.zeros((n, n, 3, 3))
    u[..., 0] = (u0 * np.sin(k * X) * np.cos(k * Y))[:, :, None]
    u[..., 1] = (-u0 * np.cos(k * X) * np.sin(k * Y))[:, :, None]
    rho = 1.0 - 0.75 * u0**2 * (np.cos(2 * k * X) + np.cos(2 * k * Y))
    fluid = Fluid(LatticeConfig((n, n, 3), tau), device)
    fluid.set_equilibrium(np.repeat(rho[:, :, None], 3, axis=2), u)
    nu = (tau - 0.5) / 3.0
    fluid.advance(20)  # let the initial non-equilibrium transient pass
    e1 = (fluid.velocity() ** 2).sum()
    steps = int(0.5 / (2.0 * nu * k * k))
    fluid.advance(steps)
    e2 = (fluid.velocity() ** 2).sum()
    rate = -np.log(e2 / e1) / (2.0 * steps)  # kinetic energy decays at twice the velocity rate
    assert rate == pytest.approx(2.0 * nu * k * k, rel=0.01)


def test_mass_conserved_in_closed_box(device):
    cfg = LatticeConfig(
        (8, 8, 8), 0.7, faces={f: "wall" for f in ("x-", "x+", "y-", "y+", "z-", "z+")}, body_force=(0.0, 1e-5, -2e-5)
    )
    fluid = Fluid(cfg, device)
    rng = np.random.default_rng(1)
    fluid.set_equilibrium(1.0 + 0.01 * rng.standard_normal((8, 8, 8)), 0.01 * rng.standard_normal((8, 8, 8, 3)))
    m0 = fluid.mass()
    fluid.advance(1000)
    assert abs(fluid.mass() - m0) < 1e-6 * m0
    assert np.isfinite(fluid.velocity()).all()
