"""The stages of a step (warpfib/simulation.py lists them in their order), one object each.

A stage is built once from the parts of the run it drives and keeps its own constants; its
`apply()` launches kernels and nothing else (it reads nothing back and allocates nothing, so a
captured step replays: warpfib/replay.py). A stage with outputs has `observables()`; a stage
that evolves arrays of its own has `state()` and `load_state()`, and the run's State holds it
(warpfib/state.py). The motion stage is the body–fluid coupling (warpfib/coupling.py).
"""

import numpy as np
import warp as wp


class Markers:
    """1. The markers to the world frame: the impeller's at the clock's angle (warpfib.impeller),
    the particles' from the bodies' pose and, for flexible cylinders, their bent shape
    (warpfib/markers.py, warpfib/fiber.py)."""

    def __init__(self, markers=None, bodies=None, fiber=None, impeller=None):
        self.markers, self.bodies, self.impeller = markers, bodies, impeller
        self.shape = None if fiber is None else fiber.shape

    def apply(self):
        if self.impeller is not None:
            self.impeller.place()
        if self.markers is not None:
            self.place()

    def place(self, bodies=None):
        """The particles' markers, or those of the bodies flagged in `bodies` (per-body int32, device)."""
        self.markers.place(self.bodies.pose, self.shape, bodies)


class Forcing:
    """2. Immersed-boundary forcing (warpfib/immersed.py): the force field of this step at every
    marker at once, the particles' and then the impeller's (their load ranges about the bodies'
    centres, then the impeller's), and the fluid's load on each range; then the fluid's torque
    on the impeller starts this step's torque record (warpfib.impeller).

    position, velocity: all markers; centres: the load ranges' centres; body_centres: the
    particles' centres copied in front of the impeller's each step (with an impeller and
    particles), else None; clock: the run's Clock, the step of the impeller's outputs."""

    def __init__(self, ib, position, velocity, centres, body_centres=None, impeller=None, clock=None):
        self.ib, self.position, self.velocity, self.centres = ib, position, velocity, centres
        self.body_centres, self.impeller, self.clock = body_centres, impeller, clock

    @classmethod
    def of(cls, ib, markers, bodies, impeller, clock):
        """The forcing of a run: the particles' markers (a MarkerSet) about their centres or, with
        an impeller, the markers it shares with them (Impeller.share) and its own, all at once."""
        if impeller is None:
            return cls(ib, markers.position, markers.velocity, bodies.position32)
        centres = None if bodies is None else bodies.position32
        arrays = (impeller.forcing_position, impeller.forcing_velocity, impeller.centres)
        return cls(ib, *arrays, centres, impeller, clock)

    def apply(self):
        if self.body_centres is not None:
            wp.copy(self.centres, self.body_centres, count=len(self.body_centres))
        self.ib.apply(self.position, self.velocity, self.centres)
        if self.impeller is not None:
            self.impeller.record_fluid_torque(self.ib.segment_torque)

    def observables(self) -> dict:
        """The impeller's turn, torques and power numbers (warpfib.impeller), if there is one."""
        return {} if self.impeller is None else self.impeller.observables(self.clock.step)


class InsideMomentum:
    """3. The fluid momentum inside each free body and each segment of a free rod (Kempe &
    Froehlich; warpfib/immersed.py), from the forced velocity, for the motion stage's load."""

    def __init__(self, internal, bodies, fiber=None):
        self.internal, self.bodies = internal, bodies
        self._bent = () if fiber is None else (fiber.shape.offset, fiber.shape.quat)

    def apply(self):
        self.internal.measure(self.bodies.position32, self.bodies.quat32, *self._bent)


class FlowHold:
    """4. Flow-rate control (warpfib/flow.py): every INTERVAL steps the body force from the measured
    flow rate, after the forcing, whose force field is part of the momentum it measures."""

    def __init__(self, flow):
        self.flow = flow

    def apply(self):
        self.flow.update()

    def observables(self) -> dict:
        return {
            "body_force": np.float64(self.flow.force),
            "superficial_velocity": np.float64(self.flow.superficial_velocity()),
        }


class Lattice:
    """5. The fused stream–collide of the lattice (warpfib/fluid.py), which ticks the clock."""

    def __init__(self, fluid):
        self.fluid = fluid

    def apply(self):
        self.fluid.step()


class ContactForces:
    """6. Marker contacts (paper Table 2; warpfib/contacts.py): the search where the device finds
    it due, and this step's forces between particles, with the walls and the impeller.

    Evolves (checkpoint contacts/extremes): the extremes since the last output row, which the
    next row reports."""

    def __init__(self, contacts, bodies, wall_velocity):
        self.contacts, self.bodies, self.wall_velocity = contacts, bodies, wall_velocity

    def apply(self):
        self.contacts.compute(self.bodies.pose, self.wall_velocity)

    def observables(self) -> dict:
        diagnostics = self.contacts.diagnostics()
        return {
            "contact_pairs": np.int64(diagnostics.active_pairs),
            "wall_contacts": np.int64(diagnostics.wall_contacts),
            "smallest_gap": np.float64(diagnostics.smallest_gap),
            "closest_distance": np.float64(diagnostics.closest_distance),
            "largest_contact_force": np.float64(diagnostics.largest_force),
        }

    def state(self) -> dict:
        return {"contacts/extremes": self.contacts.extremes.numpy().copy()}

    def load_state(self, state: dict):
        self.contacts.extremes.assign(state["contacts/extremes"])

    def layout(self) -> tuple:
        """The partner list, which an output read grows (a new array): a step launches with it."""
        return (self.contacts.partners.ids.ptr,)


class Bending:
    """7. Flexible cylinders (warpfib/fiber.py): the fiber model advances under this step's
    segment forces (fluid and contacts) in the frame they were measured in, before the bodies
    move, and shapes the markers of the next step. A free rod takes out the fluid momentum inside
    its segments, as the free bodies do. A rod in a scene with contacts takes its fluid load here
    and bends in the motion stage's sub-steps (warpfib/coupling.py, advance_in_contact)."""

    def __init__(self, fiber, ib, bodies, contacts=None, internal=None):
        self.fiber, self.ib, self.bodies = fiber, ib, bodies
        self.contact_force = None if contacts is None else contacts.segment_force
        self.inside = internal.segment_linear if internal is not None and fiber.takes_inside else None

    def apply(self):
        quat = self.bodies.quat32
        if self.fiber.substeps > 1:
            self.fiber.load(self.ib.segment_force, quat, self.inside)
        else:
            self.fiber.step(self.ib.segment_force, self.contact_force, quat, self.inside)

    def observables(self) -> dict:
        return self.fiber.observables()
