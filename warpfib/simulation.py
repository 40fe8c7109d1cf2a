"""The orchestrator: one `step()` in a fixed order, with only the stages the scene needs.

Order of a step with particles:
  1. markers to the world frame from the body state (positions, surface velocities);
  2. immersed-boundary forcing: the force field for this step and the fluid's load per segment;
  3. fluid momentum inside each free body and each segment of a free rod (Kempe & Froehlich),
     from the forced velocity;
  4. fused stream–collide of the lattice; marker contacts (paper Table 2) while it runs;
  5. flexible cylinders only: the fiber model (warpfib/fiber.py) advances under this step's
     segment loads, in the frame they were measured in, and shapes the markers of the next step
     (a rod in a scene with contacts: takes this step's filtered fluid load, and bends in 6);
  6. Newton–Euler update of the bodies from hydrodynamic force + net gravity and, in a scene
     with contacts, their forces, in sub-steps that recompute them (and bend a rod under them).
A scene without particles runs stage 4 alone; rigid particles skip stage 5 entirely. A scene
with a [flow] sets the body force from the measured flow rate before stage 4, every
flow.INTERVAL steps (after stage 2, whose force field is part of the momentum it measures).
A scene with an [impeller] places its markers at the prescribed angle in stage 1 and forces
them with the particles' in stage 2 (a single-phase tank runs stages 1, 2 and 4); they are the
contacts' obstacle, and the torque on them is recorded in stages 2 and 5 (warpfib.impeller).

A step launches kernels and nothing else: it reads nothing back, allocates nothing, and
everything its kernels need that changes from step to step is on the device, the step number
included (`clock`, kernels/clock.py, advanced with the lattice step). So every pair of steps
launches the same, and `advance` replays a captured pair as a CUDA graph.
"""

import dataclasses
import warnings

import numpy as np
import warp as wp

from warpfib import units
from warpfib.bodies import RigidBodies, cylinder_inertia, net_gravity, sphere_inertia
from warpfib.contacts import Contacts, skin_for, template_capsule
from warpfib.fiber import VIRTUAL_MASS as FIBER_VIRTUAL_MASS
from warpfib.fiber import LinearBeamModel, RodModel
from warpfib.flow import FlowRateControl
from warpfib.fluid import Fluid
from warpfib.immersed import ImmersedBoundary, InternalMomentum, body_node_bound
from warpfib.impeller import Impeller, compact
from warpfib.kernels import clock as clock_kernels
from warpfib.kernels import coupling, fixed_point, health
from warpfib.markers import MarkerSet, cylinder_template, sphere_template
from warpfib.scene.checks import MACH_LIMIT
from warpfib.scene.model import TIP_SPEED

# Markers sit this far inside the surface: with trilinear forcing the effective hydrodynamic
# surface lies about 0.3 cells outside the markers (Breugem 2012); with it a sphere's
# periodic-array drag is within 5 % (tests/test_immersed.py), without it clearly too high.
RETRACTION = 0.3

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


def contact_speed(scene) -> float:
    """The fastest a body's marker may move, cells a step, for the contact skin: the scene's own
    estimate of its particles' and liquid's speeds (Scene.speeds, an impeller's blade tip left to
    `contact_skin`) or the speed of the lattice's Mach limit, whichever is larger (a body that
    outruns the latter breaks the lattice first)."""
    speeds = [v for k, v in scene.speeds().items() if k != TIP_SPEED]
    return max([units.SOUND_SPEED * MACH_LIMIT, *speeds])


def contact_skin(scene) -> float:
    """Cells the contact search of `scene` reaches past the force reach (warpfib.contacts.skin_for):
    its bodies at `contact_speed`, its impeller (the contacts' obstacle) at the blade-tip speed."""
    tip = 0.0 if scene.impeller is None else scene.impeller.tip_speed
    return skin_for(contact_speed(scene), tip)


def advance_in_contact(
    bodies, contacts, load, total, n_segments: int, place, wall_velocity=None, impeller=None, fiber=None
):
    """The body update of a step in CONTACT_SUBSTEPS sub-steps, contacts recomputed at each.

    Table 2's springs and lubrication over hundreds of marker pairs are far stiffer than the
    fluid load: a light body (d = 6) integrated once a lattice step overshoots them. The load
    (force, torque: per-body vec3d device arrays, the filtered fluid load and gravity) stays for
    the whole step; the contacts (`Contacts`, computed for this step) follow the bodies, over
    the pairs of the last search (its skin covers the step). Whether anything touches is known
    on the device only, so every step sub-steps: where nothing is near, the contact kernels
    return at once and the sub-steps integrate the same load in four parts. total: scratch
    (force, torque) arrays; n_segments: contact ranges per body; place(flags) moves the markers
    of the flagged bodies (per-body int32 device array); impeller: the `Impeller` that is the
    contacts' obstacle, whose solids torque each sub-step adds to (weighted by its share);
    fiber: the flexible cylinders' rod (warpfib/fiber.py, its `load` done for this step), which
    each sub-step bends under that sub-step's contacts before the bodies move (the next
    sub-step's `place` puts the markers on its new shape)."""
    for k in range(CONTACT_SUBSTEPS):
        if k:
            place(contacts.near)  # the contact forces read only these bodies' markers
            contacts.forces(bodies.position32, bodies.quat32, wall_velocity)
        if fiber is not None:
            fiber.substep(contacts.segment_force, bodies.quat32)
        if impeller is not None:
            impeller.add_solids_torque(contacts.obstacle_total_torque, 1.0 / CONTACT_SUBSTEPS)
        wp.launch(
            coupling.add_segment_loads,
            bodies.n,
            [*load, contacts.segment_force, contacts.segment_torque, n_segments, *total],
            device=bodies.device,
        )
        bodies.advance(*total, 1.0 / CONTACT_SUBSTEPS)


def forcing_template(particles, marker_spacing: float):
    """The particle's marker template, retracted and sorted by segment (one contiguous range each)."""
    if particles.shape == "sphere":
        t = sphere_template(particles.diameter, marker_spacing)
    else:
        t = cylinder_template(particles.diameter, particles.length, marker_spacing, particles.segments or 1)
    order = np.argsort(t.segment, kind="stable")
    return dataclasses.replace(
        t,
        positions=(t.positions - RETRACTION * t.normals)[order],
        normals=t.normals[order],
        areas=t.areas[order],
        segment=t.segment[order],
    )


class Simulation:
    """Fluid, bodies and their coupling for one scene on one device.

    replay: whether `advance` replays captured pairs of steps (on by default on CUDA in one
    process; Warp replays CPU captures too, which the tests use).
    """

    def __init__(self, scene, device=None):
        self.scene = scene
        self.fluid = self._make_fluid(scene.lattice_config(), device)
        self.fluid.set_equilibrium()
        self.device = self.fluid.device
        self.clock = wp.zeros(1, dtype=int, device=self.device)  # the step count on the device, = steps
        self.replay = self.device.is_cuda and self.fluid.comm is None
        self._graphs, self._graph_layout = {}, None  # captured pairs of steps by first buffer (see advance)
        self._warm = False  # a step ran since the set-up or the last load_state
        self.flow = None
        if scene.flow is not None:
            self.flow = FlowRateControl(self.fluid, scene.flow.superficial_velocity, scene.flow.axis, self.clock)
        self.particles = scene.particles
        self.ib = self.internal = self.impeller = self.contacts = None
        if scene.impeller is not None:
            self.impeller = Impeller(
                scene.impeller,
                scene.forcing.marker_spacing,
                RETRACTION,
                self.device,
                history=scene.output.interval,
                clock=self.clock,
            )
        if self.particles is not None:
            self._build_bodies(scene)
        elif self.impeller is not None:  # a single-phase tank: the impeller's markers alone
            ranges = self.impeller.append_ranges(np.zeros(0), np.zeros(1, dtype=int), np.zeros(0, dtype=int))
            self.ib = ImmersedBoundary(self.fluid, *ranges, scene.forcing.iterations)

    def _make_fluid(self, config, device) -> Fluid:
        """The lattice of the run (a decomposed run holds one slab of it: warpfib.parallel)."""
        return Fluid(config, device)

    @property
    def steps(self) -> int:
        return self.fluid.steps

    def _build_bodies(self, scene):
        p, d = self.particles, self.device
        n = p.count
        mass = np.full(n, p.mass)
        if p.shape == "sphere":
            inertia = sphere_inertia(mass, p.diameter)
        else:
            inertia = cylinder_inertia(mass, p.diameter, p.length)
        self.bodies = RigidBodies(p.positions, p.quaternions, mass, inertia, motion=p.motion, device=d)
        self.gravity_force = net_gravity(mass, np.full(n, p.volume), np.asarray(scene.gravity))
        self._gravity = wp.array(self.gravity_force, dtype=wp.vec3d, device=d)
        template = forcing_template(p, scene.forcing.marker_spacing)
        # with an impeller, one immersed boundary forces the particles' markers and then its own
        shared = None if self.impeller is None else self.impeller.share(n * template.count, n)
        self.markers = MarkerSet([(template, b) for b in range(n)], d, out=shared)
        per_body = np.bincount(template.segment, minlength=template.n_segments)
        self.n_segments = template.n_segments
        counts = np.tile(per_body, n)
        segment_start = np.concatenate([[0], np.cumsum(counts)])
        segment_body = np.repeat(np.arange(n), template.n_segments)
        ranges = (np.tile(template.areas, n), segment_start, segment_body)
        capacity = n * body_node_bound(p, RETRACTION)
        if self.impeller is not None:
            ranges = self.impeller.append_ranges(*ranges)
            capacity += self.impeller.node_bound()
        self.ib = ImmersedBoundary(self.fluid, *ranges, scene.forcing.iterations, node_capacity=capacity)
        self.contacts = None
        if scene.contacts.enabled:
            stirred = self.impeller is not None
            self.contacts = Contacts(
                self.markers,
                scene.domain.shape,
                scene.domain.periodic,
                RETRACTION,
                scene.contacts,
                obstacle=self.impeller.obstacle() if stirred else None,
                segment_start=segment_start,
                obstacle_speed=self.impeller.marker_speed if stirred else 0.0,
                skin=contact_skin(scene),
                deforming=not p.rigid,
                block=self.fluid.block,
                comm=self.fluid.comm,
                record_loads=False,  # a run reads only the sums
            )
        if p.motion == "free":
            sphere = p.shape == "sphere"
            half = 0.0 if sphere else 0.5 * p.length
            segments = 1 if p.rigid else self.n_segments
            self.internal = InternalMomentum(
                self.fluid, [0.5 * p.diameter] * n, [half] * n, [int(sphere)] * n, segments
            )
            self._partials = (self.internal.linear, self.internal.angular)
        else:  # nothing to sum
            self._partials = (wp.zeros((n, fixed_point.COUNTED), dtype=wp.int64, device=d),) * 2
        # momentum inside the bodies last step (valid once _inside_known), filtered load, and the
        # first step with a non-finite load: all on the device, read only by state() and checks
        self._inside = (wp.zeros(n, dtype=wp.vec3d, device=d), wp.zeros(n, dtype=wp.vec3d, device=d))
        self._inside_known = False
        self._load = (wp.zeros(n, dtype=wp.vec3d, device=d), wp.zeros(n, dtype=wp.vec3d, device=d))
        self._total = (wp.zeros(n, dtype=wp.vec3d, device=d), wp.zeros(n, dtype=wp.vec3d, device=d))
        self._bad_step = wp.full(1, coupling.NO_STEP, dtype=int, device=d)
        self._beta = VIRTUAL_MASS / p.gamma
        self.fiber = None
        if not p.rigid:
            self.fiber = self._build_fiber(scene, template)
            # the bent shape, n_bodies * n_segments: a body-frame point p of segment s goes to R_s p + offset_s
            self._segment_offset, self._segment_quat = self.fiber.shape.offset, self.fiber.shape.quat

    def _build_fiber(self, scene, template):
        """The bending model of flexible cylinders (particles.bending), all on the device. The
        contact capsules it widens are those of the contacts, if any."""
        p = self.particles
        common = {
            "n_bodies": p.count,
            "n_segments": self.n_segments,
            "length": p.length,
            "diameter": p.diameter,
            "mass": p.mass,
            "clamped": p.clamp,
            "gravity": self._gravity,
            "clock": self.clock,
            "base_radius": template_capsule(template, RETRACTION)[1],
            "capsule_radius": None if self.contacts is None else self.contacts.radius,
            "device": self.device,
        }
        if p.bending in ("linear", "paper"):
            return LinearBeamModel(**common, bending_stiffness=p.bending_stiffness, paper=p.bending == "paper")
        substeps = 1 if self.contacts is None else CONTACT_SUBSTEPS  # contacts bend it in the body's sub-steps
        return RodModel(
            **common,
            bending_stiffness=p.bending_stiffness,
            beta=FIBER_VIRTUAL_MASS / p.gamma,
            marker_spacing=scene.forcing.marker_spacing,
            substeps=substeps,
        )

    def step(self):
        """One step: its stages (module docstring) as kernel launches."""
        if self.ib is not None:
            self._force_fluid()
        if self.flow is not None:
            self.flow.update()  # after the forcing: it measures the momentum this collision sees
        self.fluid.step()
        wp.launch(clock_kernels.tick, 1, [self.clock], device=self.device)  # with the lattice's count
        self._warm = True
        if self.particles is None:
            return
        if self.contacts is not None:
            b = self.bodies
            self.contacts.compute(
                b.position32, b.quat32, self.fluid.wall_velocity, body_velocity=b.velocity32, body_omega=b.omega32
            )
        if self.fiber is not None:
            self._bend()
        self._move_bodies()

    def advance(self, n: int):
        """n steps. With `replay` on, two consecutive steps (both buffer parities of the lattice)
        are captured once as a graph, and the graph replays every pair. Eager steps: the first
        after the set-up or a load_state (it loads the kernels and starts the internal-momentum
        differences), an odd one left over, and all of them where nothing replays: over MPI
        (`replay` is off: the halo exchange and the load sums call MPI between kernels)."""
        end = self.steps + n
        while self.steps < end:
            if end - self.steps < 2 or not self._replayable():
                self.step()
                continue
            start = self.fluid.populations.ptr  # the lattice's buffer, which a pair of steps returns to
            graph = self._pair_graph(start)
            if graph is None:
                with wp.ScopedCapture(device=self.device) as capture:
                    self.step()  # the host's share of these two steps now, the device's at the launch below
                    self.step()
                graph = self._graphs[start] = capture.graph
                wp.capture_launch(graph)
                continue
            pairs = (end - self.steps) // 2
            for _ in range(pairs):
                wp.capture_launch(graph)
            self._replayed(2 * pairs)

    def _replayable(self) -> bool:
        """Whether the next two steps launch what a captured pair launched (see advance)."""
        return self.replay and self._warm

    def _pair_graph(self, start: int):
        """The captured pair that starts from the lattice buffer at `start`, or None. The arrays a
        step launches with are made once, but for the contacts' partner list, which grows
        between outputs: a new one drops the pairs captured with the old."""
        layout = None if self.contacts is None else self.contacts.partners.ids.ptr
        if layout != self._graph_layout:
            self._graphs, self._graph_layout = {}, layout
        return self._graphs.get(start)

    def _replayed(self, steps: int):
        """The host's share of `steps` replayed steps (an even number: the lattice is back in
        its buffer): the step count, and the bodies' time, one unit a step."""
        self.fluid.steps += steps
        if self.particles is not None:
            self.bodies.time += steps

    def _place_markers(self, bodies=None):
        """All markers, or those of the bodies flagged in `bodies` (per-body int32, device)."""
        self.markers.place(self.bodies.pose, None if self.fiber is None else self.fiber.shape, bodies)

    def _force_fluid(self):
        if self.impeller is not None:
            self.impeller.place()
        if self.particles is not None:
            self._place_markers()
        if self.impeller is None:
            self.ib.apply(self.markers.position, self.markers.velocity, self.bodies.position32)
        else:  # all markers at once, then the fluid's torque on the impeller's
            self.impeller.force(self.ib, None if self.particles is None else self.bodies.position32)
        if self.internal is not None:
            bent = () if self.fiber is None else (self._segment_offset, self._segment_quat)
            self.internal.measure(self.bodies.position32, self.bodies.quat32, *bent)

    def _per_segment(self, array) -> np.ndarray:
        """The particles' rows of a per-segment array (an impeller's load ranges follow them)."""
        rows = self.particles.count * self.n_segments
        return array.numpy()[:rows].astype(np.float64).reshape(self.particles.count, self.n_segments, 3)

    def hydrodynamic_loads(self):
        """Force and torque of the fluid on each body (n, 3) from this step's forcing, in float64."""
        return self._per_segment(self.ib.segment_force).sum(axis=1), self._per_segment(self.ib.segment_torque).sum(
            axis=1
        )

    def _move_bodies(self):
        """The filtered load (kernels/coupling.py) and the body update, all on the device."""
        b, n, d = self.bodies, self.particles.count, self.device
        measured = self.internal is not None
        wp.launch(
            coupling.filtered_loads,
            n,
            [
                self.ib.segment_force,
                self.ib.segment_torque,
                self.n_segments,
                int(measured),
                *self._partials,
                int(self._inside_known),
                *self._inside,
                self._gravity,
                self._beta,
                self.clock,
                *self._load,
                self._bad_step,
            ],
            device=d,
        )
        self._inside_known = measured
        if self.contacts is not None:
            advance_in_contact(
                b,
                self.contacts,
                self._load,
                self._total,
                self.n_segments,
                self._place_markers,
                self.fluid.wall_velocity,
                self.impeller,
                self._substepped_fiber(),
            )
        else:
            b.advance(*self._load)

    def _bend(self):
        """Flexible cylinders: the fiber model advances under this step's segment forces (fluid
        and contacts) in the frame they were measured in, before the bodies move, and shapes the
        markers of the next step (warpfib/fiber.py)."""
        # free rods take out the fluid momentum inside their segments, as the free bodies do
        inside = self.internal.segment_linear if self.internal is not None and self.fiber.takes_inside else None
        if self._substepped_fiber() is not None:  # the contacts bend it in the body's sub-steps
            self.fiber.load(self.ib.segment_force, self.bodies.quat32, inside)
            return
        contact = None if self.contacts is None else self.contacts.segment_force
        self.fiber.step(self.ib.segment_force, contact, self.bodies.quat32, inside)

    def _substepped_fiber(self):
        """The fiber model, if it bends in the contact sub-steps (a rod in a scene with contacts)."""
        return self.fiber if self.fiber is not None and self.fiber.substeps > 1 else None

    def centerlines(self) -> np.ndarray:
        """Body-frame centreline points at the segment edges (n, n_s + 1, 3), for playback."""
        return self.fiber.edges()

    def observables(self) -> dict:
        """One output row: time, held flow (body force, measured superficial velocity), impeller
        (turn, torques and power numbers, warpfib.impeller), particle state, settling Reynolds
        number -v.g^ d / nu (with gravity), bending (warpfib/fiber.py, `observables`). With an
        impeller the particle arrays are float32 (impeller.compact)."""
        row = {"step": np.int64(self.steps), "time": np.float64(self.steps)}
        if self.flow is not None:
            row |= {
                "body_force": np.float64(self.flow.force),
                "superficial_velocity": np.float64(self.flow.superficial_velocity()),
            }
        if self.impeller is not None:
            row |= self.impeller.observables(self.steps)
        if self.particles is None:
            return row
        b = self.bodies.state()
        row |= {"position": b["position"], "quaternion": b["quat"], "velocity": b["velocity"], "omega": b["omega"]}
        g = np.asarray(self.scene.gravity, dtype=np.float64)
        if np.any(g):  # without gravity nothing settles
            down = g / np.linalg.norm(g)
            row["settling_reynolds"] = units.settling_reynolds(
                b["velocity"] @ down, self.particles.diameter, self.fluid.config.viscosity
            )
        if self.contacts is not None:
            diagnostics = self.contacts.diagnostics()
            row |= {
                "contact_pairs": np.int64(diagnostics.active_pairs),
                "wall_contacts": np.int64(diagnostics.wall_contacts),
                "smallest_gap": np.float64(diagnostics.smallest_gap),
                "closest_distance": np.float64(diagnostics.closest_distance),
                "largest_contact_force": np.float64(diagnostics.largest_force),
            }
        if self.fiber is not None:
            row |= self.fiber.observables()
        return row if self.impeller is None else compact(row)

    def state(self) -> dict:
        """Everything that evolves, as numpy arrays: a checkpoint from which `load_state` resumes
        bit-identically on the same device. The force field is not kept: each step clears it
        where the last step spread and spreads anew, so after a resume it starts from zero, as
        it would be at that point of an uninterrupted run."""
        state = {"fluid/populations": self.fluid.populations.numpy()}
        if self.flow is not None:
            state |= self.flow.state()
        if self.impeller is not None:
            state |= self.impeller.state()
        if self.particles is not None:
            state |= {f"bodies/{k}": np.asarray(v) for k, v in self.bodies.state().items()}
            state |= {"coupling/load_force": _host(self._load[0]), "coupling/load_torque": _host(self._load[1])}
            if self.fiber is not None:
                state |= self.fiber.state()
            if self._inside_known:
                state |= {
                    "coupling/inside_linear": _host(self._inside[0]),
                    "coupling/inside_angular": _host(self._inside[1]),
                }
            if self.contacts is not None:  # extremes since the last output row, which the next row reports
                state["contacts/extremes"] = _host(self.contacts.extremes)
        return state

    def load_state(self, step: int, state: dict):
        self.fluid.load_populations(state["fluid/populations"], step)
        self.clock.fill_(int(step))
        self._warm = False
        if self.flow is not None:
            self.flow.load_state(state)
        if self.impeller is not None:
            self.impeller.load_state(state)
        if self.particles is not None:
            self.bodies.from_state({k.removeprefix("bodies/"): v for k, v in state.items() if k.startswith("bodies/")})
            for array, key in zip(self._load, ("coupling/load_force", "coupling/load_torque")):
                array.assign(state[key])
            if self.fiber is not None:
                self.fiber.load_state(state)
            if self.contacts is not None:
                self.contacts.extremes.assign(state["contacts/extremes"])
            inside = ("coupling/inside_linear", "coupling/inside_angular")
            self._inside_known = inside[0] in state
            if self._inside_known:
                for array, key in zip(self._inside, inside):
                    array.assign(state[key])

    def check_diverged(self):
        """Raise FloatingPointError naming what diverged (the run stops with a clear message):
        particle loads (with the first step they went non-finite) and states, then the fluid,
        whose non-finite cells one device pass counts."""
        if self.particles is not None:
            self._check_particles()
        cells = self._nonfinite_cells()
        if cells:
            raise FloatingPointError(
                f"non-finite fluid populations in {cells} of {self.fluid.block.cells} cells at step {self.steps}"
            )

    def _nonfinite_cells(self) -> int:
        """Cells of the lattice with a non-finite population (one device pass)."""
        bad = wp.zeros(1, dtype=int, device=self.device)
        count_nonfinite = health.make_count_nonfinite(self.fluid.config.storage)
        wp.launch(count_nonfinite, self.fluid.grid, [self.fluid.populations, bad], device=self.device)
        return int(bad.numpy()[0])

    def _check_particles(self):
        self.ib.check()
        b = self.bodies
        bad = int(self._bad_step.numpy()[0])
        if bad != coupling.NO_STEP:
            raise FloatingPointError(f"non-finite load on a particle at step {bad}")
        if self.fiber is not None:
            self.fiber.check()
        unconverged = b.unconverged_steps()
        if unconverged:
            warnings.warn(
                f"{unconverged} body updates by step {self.steps} did not converge the mid-step angular "
                "velocity: |omega| dt is too large",
                stacklevel=2,
            )
        state = b.state()
        for name in ("position", "velocity", "omega", "quat"):
            if not np.isfinite(state[name]).all():
                raise FloatingPointError(f"particle {name} became non-finite at step {self.steps}")
        position = state["position"]
        # A centre beyond a wall means the coupling blew up before anything went non-finite.
        walled = ~np.asarray(self.scene.domain.periodic)
        size = np.asarray(self.scene.domain.shape, dtype=np.float64)
        outside = ((position < 0.0) | (position > size)) & walled
        if outside.any():
            i = int(np.flatnonzero(outside.any(axis=1))[0])
            raise FloatingPointError(
                f"particle {i} left the domain at step {self.steps} (centre {position[i].round(2).tolist()})"
            )


def _host(array: wp.array) -> np.ndarray:
    """A host copy (on the CPU .numpy() is a view of the device memory)."""
    return array.numpy().copy()
