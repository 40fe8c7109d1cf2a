"""The body–fluid coupling: each body's load from the fluid, gravity and its contacts, and the
body update under it (the motion stage of a step, warpfib/simulation.py).

The fluid's load on a body is the sum of the immersed boundary's loads on the segments of its
range (kernels/bodies.py `Segments`) plus, for a free body, the change of the fluid momentum
inside it since the last step (Kempe & Froehlich); with gravity minus buoyancy it is low-pass filtered by the virtual-mass update
(VIRTUAL_MASS, kernels/coupling.py `filtered_loads`), and the bodies advance under it, in a scene
with contacts in CONTACT_SUBSTEPS sub-steps that recompute the contacts (`advance_in_contact`).
"""

import warnings

import numpy as np
import warp as wp

from warpfib.kernels import coupling as kernels
from warpfib.kernels import fixed_point

# Virtual-mass coefficient C of the body update (Schwarz, Kempe & Froehlich 2015):
# (m + C m_f) dv/dt = F + C m_f (dv/dt)_lagged on both sides, which is exact at steady state
# and damps the explicit fluid–body coupling (contacts are sub-stepped instead, see
# CONTACT_SUBSTEPS). With m_f = m / gamma it is a low-pass filter on the fluid load plus gravity,
# F_eff = (F + beta F_eff_prev) / (1 + beta), beta = C / gamma; the same for torque. Without it
# a d = 6 cylinder at gamma = 1.25 spins up unboundedly (the forcing shell outweighs the
# body); with C = 0.5 or 1 it settles to the same plateau.
VIRTUAL_MASS = 1.0

# Body sub-steps per lattice step in a scene with contacts (see advance_in_contact).
CONTACT_SUBSTEPS = 4


def body_loads(force: wp.array, torque: wp.array):
    """Per-body (force, torque) vec3d device arrays as one kernel argument (kernels/coupling.py)."""
    loads = kernels.BodyLoads()
    loads.force, loads.torque = force, torque
    return loads


def segment_loads(force: wp.array, torque: wp.array):
    """Per-segment (force, torque) vec3 device arrays as one kernel argument."""
    loads = kernels.SegmentLoads()
    loads.force, loads.torque = force, torque
    return loads


def advance_in_contact(bodies, contacts, load, total, segments, place, wall_velocity=None, impeller=None, fiber=None):
    """The body update of a step in CONTACT_SUBSTEPS sub-steps, contacts recomputed at each.

    Table 2's springs and lubrication over hundreds of marker pairs are far stiffer than the
    fluid load: a light body (d = 6) integrated once a lattice step overshoots them. The load
    (`body_loads`: the filtered fluid load and gravity) stays for the whole step; the contacts
    (`Contacts`, computed for this step) follow the bodies, over the pairs of the last search
    (its skin covers the step). Whether anything touches is known on the device only, so every
    step sub-steps: where nothing is near, the contact kernels return at once and the sub-steps
    integrate the same load in four parts. total: scratch `body_loads`; segments: the bodies'
    ranges of the contacts' segment loads (kernels/bodies.py `Segments`); place(flags) moves the
    markers of the flagged bodies (per-body int32 device array); impeller: the `Impeller` that is the contacts' obstacle, whose solids torque each
    sub-step adds to (weighted by its share); fiber: the flexible cylinders' rod
    (warpfib/fiber.py, its `load` done for this step), which each sub-step bends under that
    sub-step's contacts before the bodies move (the next sub-step's `place` puts the markers on
    its new shape)."""
    touching = segment_loads(contacts.segment_force, contacts.segment_torque)
    for k in range(CONTACT_SUBSTEPS):
        if k:
            place(contacts.near)  # the contact forces read only these bodies' markers
            contacts.forces(bodies.pose, wall_velocity)
        if fiber is not None:
            fiber.substep(contacts.segment_force, bodies.quat32)
        if impeller is not None:
            impeller.add_solids_torque(contacts.obstacle_total_torque, 1.0 / CONTACT_SUBSTEPS)
        wp.launch(kernels.add_segment_loads, bodies.n, [segments, load, touching, total], device=bodies.device)
        bodies.advance(total.force, total.torque, 1.0 / CONTACT_SUBSTEPS)


class Coupling:
    """8. The motion stage: each body's filtered load, then the bodies moved under it.

    bodies: RigidBodies; ib: the ImmersedBoundary whose first load ranges are the bodies'
    segments; segments: the bodies' ranges of them (kernels/bodies.py `Segments`); internal: the
    InternalMomentum of free bodies (None: nothing moves the fluid inside); gravity: per-body net gravity, vec3d device array; gamma: the particles' density
    ratio (beta = VIRTUAL_MASS / gamma); clock: the run's Clock (warpfib/state.py). In a scene
    with contacts: contacts, place (the markers stage's `place`), wall_velocity, the impeller
    that is the contacts' obstacle and the fiber that bends in the sub-steps (advance_in_contact).

    Evolves (checkpoint coupling/...): the filtered load and, once measured, the inside momentum
    of the last step; on the device, the first step a load went non-finite (`check`).
    """

    def __init__(
        self,
        bodies,
        ib,
        segments,
        internal,
        gravity: wp.array,
        gamma: float,
        clock,
        contacts=None,
        place=None,
        wall_velocity=None,
        impeller=None,
        fiber=None,
    ):
        n, d = bodies.n, bodies.device
        self.bodies, self.segments, self.clock = bodies, segments, clock
        self.contacts, self.place, self.wall_velocity = contacts, place, wall_velocity
        self.impeller, self.fiber = impeller, fiber
        self.gravity, self.beta = gravity, VIRTUAL_MASS / gamma
        self.fluid = segment_loads(ib.segment_force, ib.segment_torque)
        inside = self.inside = kernels.Inside()
        inside.measured, inside.known = int(internal is not None), 0
        if internal is not None:
            inside.sum_linear, inside.sum_angular = internal.linear, internal.angular
        else:  # nothing to sum
            inside.sum_linear = inside.sum_angular = wp.zeros((n, fixed_point.COUNTED), dtype=wp.int64, device=d)
        inside.linear, inside.angular = (wp.zeros(n, dtype=wp.vec3d, device=d) for _ in range(2))
        inside.fresh = wp.zeros(n, dtype=int, device=d)
        self.load = body_loads(*(wp.zeros(n, dtype=wp.vec3d, device=d) for _ in range(2)))
        self._total = body_loads(*(wp.zeros(n, dtype=wp.vec3d, device=d) for _ in range(2)))
        self.bad_step = wp.full(1, kernels.NO_STEP, dtype=int, device=d)

    def apply(self):
        """The filtered load (kernels/coupling.py), then the body update, all on the device."""
        wp.launch(
            kernels.filtered_loads,
            self.bodies.n,
            [
                self.segments,
                self.fluid,
                self.inside,
                self.gravity,
                self.beta,
                self.clock.array,
                self.load,
                self.bad_step,
            ],
            device=self.bodies.device,
        )
        self.inside.known = self.inside.measured  # from now on the difference to the last step
        if self.contacts is None:
            self.bodies.advance(self.load.force, self.load.torque)
            return
        advance_in_contact(
            self.bodies,
            self.contacts,
            self.load,
            self._total,
            self.segments,
            self.place,
            self.wall_velocity,
            self.impeller,
            self.fiber,
        )

    def follow(self, cuts):
        """After a break (kernels/bodies.py `Cuts`): the fragments share their parent's filtered load."""
        if cuts.every == 0:  # after a resume the loads are the checkpoint's
            wp.launch(
                kernels.share_loads,
                self.bodies.n,
                [cuts, self.segments, self.load, self.inside.fresh],
                device=self.bodies.device,
            )

    def state(self) -> dict:
        state = {"coupling/load_force": _host(self.load.force), "coupling/load_torque": _host(self.load.torque)}
        if self.inside.known:
            state |= {
                "coupling/inside_linear": _host(self.inside.linear),
                "coupling/inside_angular": _host(self.inside.angular),
            }
        return state

    def load_state(self, state: dict):
        """Resume from `state`; one without coupling/inside_* starts the inside's difference anew."""
        self.load.force.assign(state["coupling/load_force"])
        self.load.torque.assign(state["coupling/load_torque"])
        self.inside.known = int("coupling/inside_linear" in state)
        if self.inside.known:
            self.inside.linear.assign(state["coupling/inside_linear"])
            self.inside.angular.assign(state["coupling/inside_angular"])

    def layout(self) -> tuple:
        """Whether the last step's inside momentum is known: a step launches with it."""
        return (self.inside.known,)

    def check(self, step: int, domain):
        """Raise FloatingPointError naming the first step a body's load went non-finite, a body
        state gone non-finite, or a centre beyond a wall of `domain` (the coupling blew up before
        anything went non-finite); warn of body updates whose mid-step rotation did not converge."""
        bad = int(self.bad_step.numpy()[0])
        if bad != kernels.NO_STEP:
            raise FloatingPointError(f"non-finite load on a particle at step {bad}")
        unconverged = self.bodies.unconverged_steps()
        if unconverged:
            warnings.warn(
                f"{unconverged} body updates by step {step} did not converge the mid-step angular "
                "velocity: |omega| dt is too large",
                stacklevel=3,
            )
        state = self.bodies.state()
        for name in ("position", "velocity", "omega", "quat"):
            if not np.isfinite(state[name]).all():
                raise FloatingPointError(f"particle {name} became non-finite at step {step}")
        position = state["position"]
        outside = ((position < 0.0) | (position > np.asarray(domain.shape, dtype=np.float64))) & ~np.asarray(
            domain.periodic
        )
        if outside.any():
            i = int(np.flatnonzero(outside.any(axis=1))[0])
            raise FloatingPointError(
                f"particle {i} left the domain at step {step} (centre {position[i].round(2).tolist()})"
            )


def _host(array: wp.array) -> np.ndarray:
    """A host copy (on the CPU .numpy() is a view of the device memory)."""
    return array.numpy().copy()
