"""The lattice demo: a body-force channel between two walls against the analytic parabola."""

import numpy as np

from warpfib.fluid import Fluid, LatticeConfig


def channel(device=None, tau=0.8, collision="trt", storage="fp32", height=16, umax=0.05, tol=1e-7, report=print):
    """Run a periodic channel with walls at z = 0 and z = H to steady state.

    Returns (steps, relative max error of u_x against g z (H - z) / (2 nu)).
    """
    nu = (tau - 0.5) / 3.0
    g = 8.0 * nu * umax / height**2
    cfg = LatticeConfig(
        (4, 4, height), tau, collision, storage, faces={"z-": "wall", "z+": "wall"}, body_force=(g, 0.0, 0.0)
    )
    fluid = Fluid(cfg, device)
    fluid.set_equilibrium()
    z = np.arange(height) + 0.5
    exact = g / (2.0 * nu) * z * (height - z)
    chunk = max(100, int(0.05 * height**2 / nu))
    report(f"channel {cfg.shape} on {fluid.device}: tau={tau} ({collision}, {storage}), Re={umax * height / nu:.2f}")
    prev = None
    while True:
        fluid.advance(chunk)
        ux = fluid.velocity()[0, 0, :, 0]
        error = float(np.abs(ux - exact).max() / exact.max())
        change = np.inf if prev is None else float(np.abs(ux - prev).max() / exact.max())
        report(f"  step {fluid.steps:7d}  error vs parabola {error:.3e}  change {change:.1e}")
        if change < tol or fluid.steps >= 200 * chunk:
            return fluid.steps, error
        prev = ux
