"""Energy budget of a `Fluid`: viscous dissipation and the force field's power, for checks such
as a stirred tank's power against its dissipation (kernels/energy.py says how S is read from
the populations). Summed in float64 on the host; a diagnostic, not part of a step."""

import numpy as np
import warp as wp

from warpfib.kernels.energy import make_energy_budget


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
