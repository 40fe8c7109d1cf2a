"""Flow-rate control: a uniform body force that holds a channel's superficial velocity at a target.

Every `INTERVAL` steps the fluid's mean momentum along the flow axis is reduced on the device
and the body force for the next interval is set there (`warpfib.kernels.flow`, in float64;
nothing comes back to the host), from the fluid's momentum balance, dU/dt = F - D (D: the
friction of walls and obstacles per unit mass):

    D = F_last - (U - U_last) / h          the friction the last interval showed
    F = D + (U* - U) / T                   meet it, and close the gap to the target in ~T steps

h = INTERVAL steps, T = RESPONSE_STEPS. Why this form: a uniform force accelerates the whole
fluid at once, so with the friction met the error decays as exp(-t/T) whatever the friction
is; a plain PI controller has to learn the friction through its integral, which takes about
4 T (1 + K T) steps for friction K U, slow in a narrow gap (K ~ 12 nu / W^2). At steady state
U = U* exactly. The estimate lags the friction by one interval, which must be short against
the viscous times the friction grows on (W^2 / nu).

Both kernels run at every step and act only where the device's step count is a multiple of
INTERVAL, so a step launches the same whatever its number (a captured step replays). On one
slab of a decomposed lattice the partial sums of all slabs meet over MPI first, at update steps
only; the controller then adds the whole grid's in the same order as one process.
"""

import numpy as np
import warp as wp

from warpfib.kernels import flow as kernels
from warpfib.kernels.flow import make_total_momentum
from warpfib.kernels.lattice import make_cell_reduction

INTERVAL = 10  # steps between measurements: the reduction reads every population once (~half a step)
RESPONSE_STEPS = 50.0  # T: several intervals, so that one interval's lag in the friction stays small
BLOCK = 256
CHUNK = 8192  # cells of one z plane a block: one partial sum per block


class FlowRateControl:
    """Holds the superficial velocity along one periodic axis of a Fluid by its uniform body force.
    clock: the device's step count (kernels/clock.py), which decides the update steps."""

    def __init__(self, fluid, target: float, axis: int, clock: wp.array):
        self.fluid, self.target, self.axis, self.clock = fluid, float(target), int(axis), clock
        cfg = fluid.config
        self._kernel = make_total_momentum(cfg.storage, cfg.periodic, cfg.force_field, fluid.moving_walls)
        nx, ny, _ = cfg.shape
        chunks = -(-(nx * ny) // CHUNK)  # a plane's
        self._cells = make_cell_reduction(cfg.storage)()  # its fields: the fluid's at each reduction
        self._cells.chunk_size, self._cells.chunks = CHUNK, chunks
        block = fluid.block
        self._partial = wp.zeros((block.last - block.first) * chunks, dtype=wp.vec3, device=fluid.device)
        # the whole grid's partial sums: the slab's own ones in one process, gathered from all over MPI
        whole = block.shape[2] * chunks
        self._whole = self._partial if fluid.comm is None else wp.zeros(whole, dtype=wp.vec3, device=fluid.device)
        # the body force along the axis applied since the last update, the velocity measured then
        self._control = wp.array([0.0, np.nan], dtype=wp.float64, device=fluid.device)
        controller = self._controller = kernels.Controller()
        controller.axis, controller.cells = self.axis, float(block.cells)
        controller.target, controller.response = self.target, RESPONSE_STEPS
        controller.state = self._control

    @property
    def force(self) -> float:
        """Body force along the axis, applied since the last update (a host read)."""
        return float(self._control.numpy()[kernels.FORCE])

    def superficial_velocity(self) -> float:
        """Mean momentum density along the axis, Q / A (fluid density 1), of the current populations
        (the own planes' partial sums of every slab of a decomposed lattice, in plane order; a host read)."""
        fl = self.fluid
        self._reduce(every=1)
        partial = self._partial.numpy()[:, self.axis]
        if fl.comm is not None:
            partial = fl.comm.gather(partial)
        return float(partial.astype(np.float64).sum()) / fl.block.cells

    def update(self):
        """At a step that is a multiple of INTERVAL: measure, then set the body force for the next
        INTERVAL steps (the device decides; launched at every step)."""
        fl = self.fluid
        if fl.comm is not None and fl.steps % INTERVAL:
            return  # the slabs' sums meet in a collective MPI call: at update steps only
        self._reduce(every=INTERVAL)
        if fl.comm is not None:
            self._whole.assign(fl.comm.gather(self._partial.numpy()))
        wp.launch(
            kernels.hold_flow_rate,
            1,
            [self.clock, INTERVAL, self._whole, self._controller, fl.body_force],
            device=fl.device,
        )

    def _reduce(self, every: int):
        """The own planes' partial sums of the momentum, at steps that are multiples of `every`."""
        fl = self.fluid
        self._cells.fields = fl.fields
        wp.launch_tiled(
            self._kernel,
            dim=[self._partial.shape[0]],
            inputs=[self._cells, fl.block.first, self.clock, int(every), self._partial],
            block_dim=BLOCK,
            device=fl.device,
        )

    def state(self) -> dict:
        force, velocity = self._control.numpy()
        return {"flow/force": np.float64(force), "flow/velocity": np.float64(velocity)}

    def load_state(self, state: dict):
        force = float(state["flow/force"])
        self._control.assign(np.array([force, state["flow/velocity"]], dtype=np.float64))
        vector = np.zeros((1, 3), dtype=np.float32)
        vector[0, self.axis] = force
        self.fluid.body_force.assign(vector)
