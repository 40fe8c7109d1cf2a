"""Fibers that break: the last stage of a step in a scene with `particles.break_strain`.

Criterion: a joint j of a flexible cylinder (the rod, warpfib/fiber.py) breaks when its bending
strain eps_j = kappa_j d/2, kappa_j = theta_j / h (theta_j the angle between the tangents of
segments j - 1 and j, h = l/n_s), passes the fiber's strength eps_b (`particles.break_strain`,
or a per-fiber Weibull draw). Only inner joints break: a cantilever's clamp holds, so its first
segment stays clamped. At most one joint a fiber a step breaks, its most strained one, and a
fragment made in a step is tested from the next.

Bodies are ranges of the run's segments (kernels/bodies.py `Segments`). A scene that breaks has
a body slot a segment from the start: a fiber of count x n_s segments can end as that many
bodies and no more, so nothing is ever reallocated, the step needs no host round trip and a
captured step (warpfib/replay.py) stays valid. Body b cut at joint j keeps its first j
segments; the rest go to the slot of the segment row they start at (`child_slots`: a row starts
a body once at most), so the slots a run fills do not depend on the order threads run in.

The split (kernels/breakage.py `split`), in the parent's body frame (rotation R, centre X,
velocity V, angular velocity W): each fragment F's frame is turned by Q_F onto its mean axis,
the frame condition of a free rod of its segments (frame . psi' = 0 for the angles psi' of its
tangents Q_F^T t, warpfib/fiber.py), so that it carries its rigid motion as a body again, and
its origin is the centre of its segments, X_F = X + R c_F; the segments stay where they were.
Its velocity is the mean of its segments', V_F = V + W x R c_F + R dc_F/dt: the linear momentum
is kept exactly (the parent's segment centres and their rates have zero mean). Both fragments
turn at one angular velocity w, from

    sum_F I_F w = I W + M X x V - sum_F M_F X_F x V_F      (I: world inertias, M: masses),

so that sum_F (M_F X_F x V_F + I_F w) keeps the parent's angular momentum M X x V + I W
exactly; the angles and rates of the segments are rewritten in their fragment's frame (the
rates relative to its turn w), the filtered bending loads turned into it. Masses, inertias and
net gravity are those of a cylinder of the fragment's length. A clamped fiber's first fragment
keeps the clamp and its frame; the fragment it loses is free and turns with its segments'
angular momentum about its centre. The fragments share the parent's filtered fluid load in
proportion to their segments, and their inside momentum's difference starts anew the next step
(warpfib/coupling.py): one step's inside change of each is left out. The markers, load ranges,
contacts and inside momentum follow the new ranges (each part's `follow`).
"""

import numpy as np
import warp as wp

from warpfib.kernels import breakage as kernels
from warpfib.kernels.bodies import Cuts

EVENT = np.dtype(
    [("step", np.int64), ("body", np.int32), ("parent", np.int32), ("joint", np.int32), ("strain", np.float64)]
)


def child_slots(first: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Per segment row the body slot a body starting there takes: -1 for a fiber's first row (its
    own slot), else len(first) + the number of such rows before it."""
    rows = int(np.sum(counts))
    starts = np.zeros(rows, dtype=bool)
    starts[first] = True
    slots = len(first) + np.cumsum(~starts) - 1
    return np.where(starts, -1, slots).astype(np.int32)


class Breakage:
    """9. Breakage (module docstring): the criterion, the split and what follows it.

    fiber: the RodModel; bodies: RigidBodies of one slot a segment; gravity: the per-slot net
    gravity (vec3d, device) the coupling and the fiber read; strengths: (fibers,) eps_b per fiber;
    diameter: d; inertia, net_gravity: (n_s + 1, 3) per count c a fiber of c segments' principal
    moments and net gravity (its mass and length: the fiber's `geometry`); followers: callables follow(cuts) of the parts
    that keep something per body or segment (markers, load ranges, contacts, inside momentum,
    coupling); clock: the run's Clock.

    Evolves (checkpoint breakage/...): the ranges, the slots' masses, inertias, motions, net
    gravity, clamps and contact radii, the records of the breaks and the fresh inside flags.
    """

    def __init__(self, fiber, bodies, gravity, strengths, diameter, inertia, net_gravity, followers, clock):
        self.fiber, self.bodies, self.gravity, self.followers, self.clock = fiber, bodies, gravity, followers, clock
        d, n = bodies.device, bodies.n
        self.geometry = fiber.geometry
        first, counts = fiber.ranges()
        fibers = int(np.count_nonzero(counts))
        if n != int(counts.sum()):
            raise ValueError(f"a scene that breaks needs a body slot a segment: {counts.sum()} slots, got {n}")
        record = self.record = kernels.Record()
        record.strength = wp.array(np.asarray(strengths, dtype=np.float64), dtype=wp.float64, device=d)
        record.child_slot = wp.array(child_slots(first[:fibers], counts[:fibers]), dtype=wp.int32, device=d)
        record.parent = wp.full(n, -1, dtype=wp.int32, device=d)
        record.step = wp.full(n, kernels.NOT_YET, dtype=int, device=d)
        record.joint = wp.zeros(n, dtype=wp.int32, device=d)
        record.strain = wp.zeros(n, dtype=wp.float64, device=d)
        record.breaks = wp.zeros(1, dtype=int, device=d)
        record.diameter = float(diameter)
        self.cuts = Cuts()
        self.cuts.child, self.cuts.every = wp.full(n, -1, dtype=wp.int32, device=d), 0
        tables = self._bodies = kernels.Bodies()
        tables.state, tables.constants, tables.pose, tables.gravity = (
            bodies.arrays,
            bodies.constants,
            bodies.pose,
            gravity,
        )
        tables.inertia = wp.array(np.asarray(inertia, dtype=np.float64), dtype=wp.vec3d, device=d)
        tables.net_gravity = wp.array(np.asarray(net_gravity, dtype=np.float64), dtype=wp.vec3d, device=d)
        self.n_segments = fiber.n_segments
        self._reported = 0  # breaks new_breaks has returned

    def apply(self):
        f, d = self.fiber, self.bodies.device
        wp.launch(
            kernels.detect,
            self.bodies.n,
            [self.geometry, f.rod_state, self.record, self.cuts, self.clock.array],
            device=d,
        )
        wp.launch(
            kernels.split,
            self.bodies.n,
            [self.geometry, f.rod, f.rod_state, f.shape, f.loads, self._bodies, self.cuts, self.record],
            device=d,
        )
        self._follow()

    def _follow(self):
        for follow in self.followers:
            follow(self.cuts)
        self.fiber.reshape()

    def _evolving(self) -> dict:
        g, b, r = self.geometry, self.bodies, self.record
        return {
            "first": g.segments.first,
            "count": g.segments.count,
            "body": g.segments.body,
            "clamped": g.clamped,
            "base_radius": self.fiber.shape.base_radius,
            "mass": b.constants.mass,
            "inertia": b.constants.inertia,
            "motion": b.constants.motion,
            "gravity": self.gravity,
            "parent": r.parent,
            "step": r.step,
            "joint": r.joint,
            "strain": r.strain,
            "breaks": r.breaks,
        }

    def state(self) -> dict:
        return {f"breakage/{key}": array.numpy().copy() for key, array in self._evolving().items()}

    def load_state(self, state: dict):
        """Resume: the ranges and slots as checkpointed, everything that follows them rebuilt."""
        for key, array in self._evolving().items():
            array.assign(state[f"breakage/{key}"])
        self.cuts.every = 1
        self._follow()
        self.cuts.every = 0
        self._reported = int(self.record.breaks.numpy()[0])

    def lengths(self) -> np.ndarray:
        """Segments of the body in each slot (0: empty)."""
        return self.geometry.segments.count.numpy().copy()

    def observables(self) -> dict:
        """Per slot its body's segments and parent slot (-1: a fiber as built, or empty), the bodies
        held, their mean length in segments, the bodies per length in segments and the breaks so far."""
        counts = self.lengths()
        held = counts[counts > 0]
        return {
            "body_segments": counts.astype(np.int32),
            "body_parent": self.record.parent.numpy().astype(np.int32),
            "fiber_count": np.int64(len(held)),
            "mean_length": np.float64(held.mean()),
            "length_distribution": np.bincount(held, minlength=self.n_segments + 1).astype(np.int64),
            "breaks": np.int64(self.record.breaks.numpy()[0]),
        }

    def events(self) -> np.ndarray:
        """Every break so far (EVENT records: step, new body slot, parent slot, joint, strain), by step and slot."""
        r = self.record
        step = r.step.numpy()
        made = np.flatnonzero(step != kernels.NOT_YET)
        out = np.zeros(len(made), dtype=EVENT)
        out["step"], out["body"], out["parent"] = step[made], made, r.parent.numpy()[made]
        out["joint"], out["strain"] = r.joint.numpy()[made], r.strain.numpy()[made]
        return np.sort(out, order=["step", "body"])

    def new_breaks(self) -> np.ndarray:
        """The breaks since the last call (after a resume: since the checkpoint), as `events`."""
        events = self.events()
        new = events[self._reported :]
        self._reported = len(events)
        return new
