"""Flow-rate control: a uniform body force that holds a channel's superficial velocity at a target.

Every `INTERVAL` steps the fluid's mean momentum along the flow axis is reduced on the device
(`warpfib.kernels.flow`; one number comes back) and the body force for the next interval is set
from the fluid's momentum balance, dU/dt = F - D (D: the friction of walls and obstacles per
unit mass):

    D = F_last - (U - U_last) / h          the friction the last interval showed
    F = D + (U* - U) / T                   meet it, and close the gap to the target in ~T steps

h = INTERVAL steps, T = RESPONSE_STEPS. Why this form: a uniform force accelerates the whole
fluid at once, so with the friction met the error decays as exp(-t/T) whatever the friction
is; a plain PI controller has to learn the friction through its integral, which takes about
4 T (1 + K T) steps for friction K U, slow in a narrow gap (K ~ 12 nu / W^2). At steady state
U = U* exactly. The estimate lags the friction by one interval, which must be short against
the viscous times the friction grows on (W^2 / nu).
"""

import numpy as np
import warp as wp

from warpfib.kernels.flow import make_total_momentum

INTERVAL = 10  # steps between measurements: the reduction reads every population once (~half a step)
RESPONSE_STEPS = 50.0  # T: several intervals, so that one interval's lag in the friction stays small
BLOCK = 256
CHUNK = 8192  # cells of one z plane a block: one partial sum per block


class FlowRateControl:
    """Holds the superficial velocity along one periodic axis of a Fluid by its uniform body force."""

    def __init__(self, fluid, target: float, axis: int):
        self.fluid, self.target, self.axis = fluid, float(target), int(axis)
        cfg = fluid.config
        self._kernel = make_total_momentum(cfg.storage, cfg.periodic, cfg.force_field, fluid.moving_walls)
        nx, ny, _ = cfg.shape
        self._chunks = -(-(nx * ny) // CHUNK)  # a plane's
        block = fluid.block
        self._partial = wp.zeros((block.last - block.first) * self._chunks, dtype=wp.vec3, device=fluid.device)
        self.force = 0.0  # body force along the axis, applied since the last update
        self.velocity = None  # superficial velocity measured at the last update

    def superficial_velocity(self) -> float:
        """Mean momentum density along the axis, Q / A (fluid density 1), of the current populations
        (the own planes' partial sums of every slab of a decomposed lattice, in plane order)."""
        fl = self.fluid
        wp.launch_tiled(
            self._kernel,
            dim=[self._partial.shape[0]],
            inputs=[fl.populations, fl.force, fl.body_force, fl.wall_velocity, fl.block.first, self._chunks, CHUNK,
                    self._partial],  # fmt: skip
            block_dim=BLOCK,
            device=fl.device,
        )
        partial = self._partial.numpy()[:, self.axis]
        if fl.comm is not None:
            partial = fl.comm.gather(partial)
        return float(partial.astype(np.float64).sum()) / fl.block.cells

    def update(self):
        """Measure, then set the body force for the next INTERVAL steps."""
        velocity = self.superficial_velocity()
        friction = 0.0 if self.velocity is None else self.force - (velocity - self.velocity) / INTERVAL
        self.velocity = velocity
        self._apply(friction + (self.target - velocity) / RESPONSE_STEPS)

    def _apply(self, force: float):
        self.force = float(force)
        vector = np.zeros((1, 3), dtype=np.float32)
        vector[0, self.axis] = self.force
        self.fluid.body_force.assign(vector)

    def state(self) -> dict:
        last = np.nan if self.velocity is None else self.velocity
        return {"flow/force": np.float64(self.force), "flow/velocity": np.float64(last)}

    def load_state(self, state: dict):
        last = float(state["flow/velocity"])
        self.velocity = None if np.isnan(last) else last
        self._apply(state["flow/force"])
