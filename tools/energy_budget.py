"""Energy budget of a `Fluid`: viscous dissipation 2 rho nu S:S and the power F.u of the force
field per cell, summed in float64 on the host; a diagnostic of tools/tank_energy.py (a stirred
tank's power against its dissipation), not part of a step.

Read from the stored (post-collision, shifted) populations g and the force F of the collision
that wrote them: rho = 1 + sum g, rho u = sum g c - F/2 (the collision added F to the
momentum), and with f_eq(rho, u) the second moment of g - f_eq is
(1 - omega) Pi_neq + (1 - omega/2) (u F + F u) (TRT relaxes the even part with omega = 1/tau;
the Guo source's second moment is u F + F u). Chapman-Enskog with Guo forcing then gives the
strain rate S = -(Pi_neq + (u F + F u)/2) / (2 rho c_s^2 tau) (Krueger et al. 2017, §6.5), which
needs tau != 1 (omega = 1 leaves no non-equilibrium part after the collision).
"""

import functools

import numpy as np
import warp as wp

from warpfib.kernels.lattice import CX, CY, CZ, WQ, make_lattice_kernels


@functools.cache
def make_energy_budget(storage: str, periodic: tuple, force_field: bool, moving_walls: bool):
    lat = make_lattice_kernels(storage, periodic, force_field, moving_walls)
    sdt = lat.dtype

    @wp.kernel(enable_backward=False, module="unique", module_options={"max_unroll": 64})
    def energy_budget(
        g: wp.array4d(dtype=sdt),
        force: wp.array3d(dtype=wp.vec3),
        body_force: wp.array(dtype=wp.vec3),
        tau: float,
        out: wp.array3d(dtype=wp.vec2),
    ):
        """out = (2 rho nu S:S, F.u) of each cell."""
        k, j, i = wp.tid()
        fc = lat.cell_force(force, body_force, k, j, i)
        drho = float(0.0)
        m = wp.vec3()
        for q in range(19):
            gq = float(g[q, k, j, i])
            drho += gq
            m += gq * wp.vec3(float(wp.static(CX[q])), float(wp.static(CY[q])), float(wp.static(CZ[q])))
        rho = 1.0 + drho
        u = (m - 0.5 * fc) / rho
        usq = wp.dot(u, u)
        second = wp.mat33()
        for q in range(19):
            c = wp.vec3(float(wp.static(CX[q])), float(wp.static(CY[q])), float(wp.static(CZ[q])))
            cu = wp.dot(c, u)
            geq = wp.static(WQ[q]) * (rho - 1.0 + rho * (3.0 * cu + 4.5 * cu * cu - 1.5 * usq))
            second += (float(g[q, k, j, i]) - geq) * wp.outer(c, c)
        omega = 1.0 / tau
        uf = wp.outer(u, fc) + wp.outer(fc, u)
        neq = (second - (1.0 - 0.5 * omega) * uf) / (1.0 - omega)
        s = -(3.0 / (2.0 * rho * tau)) * (neq + 0.5 * uf)
        nu = (tau - 0.5) / 3.0
        out[k, j, i] = wp.vec2(2.0 * rho * nu * wp.ddot(s, s), wp.dot(fc, u))

    return energy_budget


class EnergyBudget:
    """Per-cell dissipation and force power of one fluid (8 B a cell, allocated here)."""

    def __init__(self, fluid):
        cfg = fluid.config
        if abs(cfg.tau - 1.0) < 1e-6:
            raise ValueError("tau = 1 leaves no non-equilibrium part in the stored populations; use tau != 1")
        self.fluid = fluid
        self._kernel = make_energy_budget(cfg.storage, cfg.periodic, cfg.force_field, fluid.moving_walls)
        self._cells = wp.zeros(fluid.grid, dtype=wp.vec2, device=fluid.device)

    def measure(self) -> tuple:
        """(∫ 2ρν S:S dV, Σ F·u) of the last collision, lattice units."""
        fl = self.fluid
        wp.launch(
            self._kernel,
            fl.grid,
            [fl.populations, fl.force, fl.body_force, fl.config.tau, self._cells],
            device=fl.device,
        )
        dissipation, power = self._cells.numpy().reshape(-1, 2).astype(np.float64).sum(axis=0)
        return float(dissipation), float(power)
