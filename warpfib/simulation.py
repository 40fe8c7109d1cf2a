"""The orchestrator: the parts of a run built from its scene, and one `step()` that applies its
stages in the paper's order (Derksen 2020, §3), only those the scene needs:

  1. markers    the markers to the world frame: the impeller's at the prescribed angle, the
                particles' from the bodies' pose (and, flexible, their bent shape);
  2. forcing    the immersed boundary's force field at every marker at once (the particles'
                and the impeller's) and the fluid's load per segment; the impeller's torque
                record starts with the fluid's;
  3. inside     the fluid momentum inside each free body and each segment of a free rod
                (Kempe & Froehlich), from the forced velocity;
  4. flow       a [flow] scene: the body force from the measured flow rate, every
                flow.INTERVAL steps (after the forcing, part of the momentum it measures);
  5. lattice    the fused stream–collide, which ticks the clock;
  6. contacts   marker contacts (paper Table 2);
  7. bending    flexible cylinders: the fiber model under this step's segment loads, which
                shapes the markers of the next step;
  8. motion     the filtered load (fluid, inside momentum, net gravity) and the Newton–Euler
                update of the bodies, in sub-steps with their contacts (warpfib/coupling.py);
  9. breakage   a scene with particles.break_strain: the fibers whose most strained joint
                passes their strength split in two there (warpfib/breakage.py).
A scene without particles runs the lattice (with a [flow], stage 4; with an [impeller],
stages 1 and 2); rigid particles skip stage 7. The stages are in warpfib/stages.py, what
evolves is registered in one State (warpfib/state.py), and the clock counts the steps.

A step launches kernels and nothing else: it reads nothing back, allocates nothing, and
everything its kernels need that changes from step to step is on the device, the step number
included (the clock's device array, kernels/clock.py). So every pair of steps launches the
same, and `advance` replays a captured pair as a graph (warpfib/replay.py).
"""

import numpy as np
import warp as wp

from warpfib import coupling, stages, units
from warpfib.breakage import Breakage
from warpfib.bodies import RigidBodies, cylinder_inertia, net_gravity, segment_ranges, sphere_inertia
from warpfib.contacts import Contacts, contact_skin, template_capsule
from warpfib.fiber import VIRTUAL_MASS as FIBER_VIRTUAL_MASS
from warpfib.fiber import LinearBeamModel, RodModel
from warpfib.flow import FlowRateControl
from warpfib.fluid import Fluid
from warpfib.immersed import ImmersedBoundary, InternalMomentum, body_node_bound
from warpfib.impeller import Impeller, compact
from warpfib.markers import RETRACTION, MarkerSet, forcing_template
from warpfib.replay import PairReplay
from warpfib.state import Named, State


class Simulation:
    """Fluid, bodies and their coupling for one scene on one device.

    stages: name -> stage of a step, in their order (module docstring); evolving: the State of
    what evolves (warpfib/state.py); clock: the step count; replay: the pairs of steps `advance`
    replays (`replay.on`: by default on CUDA in one process).
    """

    def __init__(self, scene, device=None):
        self.scene, self.particles = scene, scene.particles
        self.fluid = self._make_fluid(scene.lattice_config(), device)
        self.fluid.set_equilibrium()
        self.device, self.clock = self.fluid.device, self.fluid.clock
        self.flow = self.impeller = self.bodies = self.markers = self.ib = None
        self.gravity = self.internal = self.contacts = self.fiber = self.coupling = None
        if scene.flow is not None:
            flow = scene.flow
            self.flow = FlowRateControl(self.fluid, flow.superficial_velocity, flow.axis, self.clock.array)
        if scene.impeller is not None:
            spacing, history = scene.forcing.marker_spacing, scene.output.interval
            self.impeller = Impeller(scene.impeller, spacing, RETRACTION, self.device, history, self.clock.array)
        if self.particles is not None:
            self._build_particles(scene)
        elif self.impeller is not None:  # a single-phase tank: the impeller's markers alone
            ranges = self.impeller.append_ranges(np.zeros(0), np.zeros(1, dtype=int), np.zeros(0, dtype=int))
            self.ib = ImmersedBoundary(self.fluid, *ranges, scene.forcing.iterations)
        markers = None if self.ib is None else stages.Markers(self.markers, self.bodies, self.fiber, self.impeller)
        if self.particles is not None:
            self.coupling = self._build_coupling(markers.place)
        self.breakage = self._build_breakage() if self.scene.breaks else None
        self.stages = self._stages(markers)
        self.evolving = self._evolving()
        cuda = self.device.is_cuda and self.fluid.comm is None
        self.replay = PairReplay(self.step, self.clock, self.evolving.layout, cuda)

    def _make_fluid(self, config, device) -> Fluid:
        """The lattice of the run (a decomposed run holds one slab of it: warpfib.parallel)."""
        return Fluid(config, device)

    @property
    def steps(self) -> int:
        return self.clock.step

    def _stages(self, markers) -> dict:
        """The stages this scene needs, in the order of a step (module docstring)."""
        b, ib, fiber, internal, contacts = self.bodies, self.ib, self.fiber, self.internal, self.contacts
        every = {
            "markers": markers,
            "forcing": None if ib is None else stages.Forcing.of(ib, self.markers, b, self.impeller, self.clock),
            "inside": None if internal is None else stages.InsideMomentum(internal, b, fiber),
            "flow": None if self.flow is None else stages.FlowHold(self.flow),
            "lattice": stages.Lattice(self.fluid),
            "contacts": None if contacts is None else stages.ContactForces(contacts, b, self.fluid.wall_velocity),
            "bending": None if fiber is None else stages.Bending(fiber, ib, b, contacts, internal),
            "motion": self.coupling,
            "breakage": self.breakage,
        }
        return {name: stage for name, stage in every.items() if stage is not None}

    def _evolving(self) -> State:
        """Everything that evolves, by name (the checkpoint's keys start with these names)."""
        state = State(self.clock)
        parts = {
            "fluid": self.fluid,
            "flow": self.flow,
            "impeller": self.impeller,
            "bodies": None if self.bodies is None else Named("bodies", self.bodies),
            "coupling": self.coupling,
            "bending": self.fiber,
            "contacts": self.stages.get("contacts"),
            "breakage": self.breakage,
        }
        for name, part in parts.items():
            if part is not None:
                state.add(name, part)
        return state

    def _build_particles(self, scene):
        """Bodies, their markers, the immersed boundary (the impeller's markers after theirs), the
        contacts, the inside momentum and the fiber model; a scene that breaks has a body slot a
        segment, those past the fibers empty until a break fills them (warpfib/breakage.py)."""
        p, d, n = self.particles, self.device, self.particles.count
        template = forcing_template(p, scene.forcing.marker_spacing)
        self.n_segments = template.n_segments
        slots = n * self.n_segments if self.scene.breaks else n
        mass = np.full(slots, p.mass)
        inertia = (
            sphere_inertia(mass, p.diameter) if p.shape == "sphere" else cylinder_inertia(mass, p.diameter, p.length)
        )
        empty = slots - n  # at rest at the origin until a break fills them
        position = np.concatenate([p.positions, np.zeros((empty, 3))])
        quat = np.concatenate([p.quaternions, np.tile([0.0, 0.0, 0.0, 1.0], (empty, 1))])
        motion = np.array([p.motion] * n + ["fixed"] * empty, dtype=object)
        self.bodies = RigidBodies(position, quat, mass, inertia, motion=motion, device=d, clock=self.clock)
        net = net_gravity(mass[:n], np.full(n, p.volume), np.asarray(scene.gravity))
        net = np.concatenate([net, np.zeros((empty, 3))])
        self.gravity = wp.array(net, dtype=wp.vec3d, device=d)  # minus buoyancy, per body
        shared = None if self.impeller is None else self.impeller.share(n * template.count, slots)
        self.markers = MarkerSet([(template, b) for b in range(n)], d, out=shared, capacity=slots)
        counts = self.markers.segment_counts[:n]
        self.segments = segment_ranges(counts, d, capacity=slots)  # the markers' rows of per-segment arrays
        segment_start = np.concatenate(
            [[0], np.cumsum(np.tile(np.bincount(template.segment, minlength=self.n_segments), n))]
        )
        ranges = (np.tile(template.areas, n), segment_start, np.repeat(np.arange(n), self.n_segments))
        capacity = n * body_node_bound(p, RETRACTION)
        if self.impeller is not None:
            ranges = self.impeller.append_ranges(*ranges)
            capacity += self.impeller.node_bound()
        self.ib = ImmersedBoundary(self.fluid, *ranges, scene.forcing.iterations, node_capacity=capacity)
        if scene.contacts.enabled:
            self.contacts = self._build_contacts(scene, segment_start)
        if p.motion == "free":
            sphere = p.shape == "sphere"
            half = 0.0 if sphere else 0.5 * p.length
            segments = None if p.rigid else self.segments  # a bending cylinder: the union of its segments
            self.internal = InternalMomentum(
                self.fluid, [0.5 * p.diameter] * n, [half] * n, [int(sphere)] * n, segments
            )
        if not p.rigid:
            self.fiber = self._build_fiber(scene, template)

    def _build_breakage(self) -> Breakage:
        """The breakage stage and the parts that follow a break (warpfib/breakage.py)."""
        p, n_s, geometry = self.particles, self.n_segments, self.fiber.geometry
        mass = geometry.masses.numpy()  # per count, as the fiber model bends it
        inertia = cylinder_inertia(mass, p.diameter, geometry.lengths.numpy())
        net = net_gravity(mass, p.volume * np.arange(n_s + 1) / n_s, np.asarray(self.scene.gravity))
        segments = self.segments
        followers = [
            lambda cuts: self.markers.follow(cuts, segments),
            lambda cuts: self.ib.follow(cuts, segments),
            self.coupling.follow,
        ]
        if self.contacts is not None:
            followers.append(self.contacts.follow)
        parts = (self.fiber, self.bodies, self.gravity, p.break_strains, p.diameter, inertia, net)
        return Breakage(*parts, followers, self.clock)

    def _build_coupling(self, place) -> coupling.Coupling:
        """The motion stage; place: the markers stage's, which its contact sub-steps move markers with."""
        b, fiber = self.bodies, self.fiber
        substepped = fiber if fiber is not None and fiber.substeps > 1 else None
        parts = (b, self.ib, self.segments, self.internal, self.gravity, self.particles.gamma, self.clock)
        return coupling.Coupling(*parts, self.contacts, place, self.fluid.wall_velocity, self.impeller, substepped)

    def _build_contacts(self, scene, segment_start) -> Contacts:
        stirred = self.impeller is not None
        return Contacts(
            self.markers,
            scene.domain.shape,
            scene.domain.periodic,
            RETRACTION,
            scene.contacts,
            obstacle=self.impeller.obstacle() if stirred else None,
            segment_start=segment_start,
            segments=self.segments if self.scene.breaks else None,
            obstacle_speed=self.impeller.marker_speed if stirred else 0.0,
            skin=contact_skin(scene),
            deforming=not self.particles.rigid,
            block=self.fluid.block,
            comm=self.fluid.comm,
            record_loads=False,  # a run reads only the sums
        )

    def _build_fiber(self, scene, template):
        """The bending model of flexible cylinders (particles.bending), all on the device. The
        contact capsules it widens are those of the contacts, if any."""
        p = self.particles
        common = {
            "n_bodies": self.bodies.n,
            "n_segments": self.n_segments,
            "length": p.length,
            "diameter": p.diameter,
            "mass": p.mass,
            "clamped": p.clamp,
            "gravity": self.gravity,
            "clock": self.clock.array,
            "base_radius": template_capsule(template, RETRACTION)[1],
            "capsule_radius": None if self.contacts is None else self.contacts.radius,
            "device": self.device,
            "segments": self.segments,
        }
        if p.bending in ("linear", "paper"):
            return LinearBeamModel(**common, bending_stiffness=p.bending_stiffness, paper=p.bending == "paper")
        substeps = 1 if self.contacts is None else coupling.CONTACT_SUBSTEPS  # contacts bend it in the sub-steps
        return RodModel(
            **common,
            bending_stiffness=p.bending_stiffness,
            beta=FIBER_VIRTUAL_MASS / p.gamma,
            marker_spacing=scene.forcing.marker_spacing,
            substeps=substeps,
        )

    def step(self):
        """One step: every stage's kernel launches, in order (module docstring)."""
        for stage in self.stages.values():
            stage.apply()

    def advance(self, n: int):
        """n steps, pairs of them replayed from a captured graph where `replay` is on (over MPI it
        is off: the halo exchange and the load sums call MPI between kernels)."""
        self.replay.advance(n)

    def state(self) -> dict:
        """Everything that evolves, as numpy arrays (warpfib/state.py): a checkpoint from which
        `load_state` resumes bit-identically on the same device. The force field is not kept:
        each step clears it where the last step spread and spreads anew, so after a resume it
        starts from zero, as it would be at that point of an uninterrupted run."""
        return self.evolving.state()

    def load_state(self, step: int, state: dict):
        self.evolving.load_state(step, state)
        self.replay.reset()

    def _per_body(self, array) -> np.ndarray:
        """A per-segment array summed over each body's segment range, float64 (n, 3)."""
        rows = array.numpy().astype(np.float64)
        ranges = zip(self.segments.first.numpy(), self.segments.count.numpy())
        return np.stack([rows[first : first + count].sum(axis=0) for first, count in ranges])

    def hydrodynamic_loads(self):
        """Force and torque of the fluid on each body (n, 3) from this step's forcing, in float64."""
        return tuple(self._per_body(a) for a in (self.ib.segment_force, self.ib.segment_torque))

    def centerlines(self) -> np.ndarray:
        """Body-frame centreline points at the segment edges (n, n_s + 1, 3), for playback."""
        return self.fiber.edges()

    def observables(self) -> dict:
        """One output row: time, held flow (body force, measured superficial velocity), impeller
        (turn, torques and power numbers, warpfib.impeller), particle state, settling Reynolds
        number -v.g^ d / nu (with gravity), contacts, bending (warpfib/fiber.py, `observables`).
        With an impeller the particle arrays are float32 (impeller.compact)."""
        row = {"step": np.int64(self.steps), "time": np.float64(self.steps)}
        for name in ("flow", "forcing"):
            if name in self.stages:
                row |= self.stages[name].observables()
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
        for name in ("contacts", "bending", "breakage"):
            if name in self.stages:
                row |= self.stages[name].observables()
        return row if self.impeller is None else compact(row)

    def new_breaks(self) -> np.ndarray:
        """The breaks since the last call (warpfib/breakage.py `Breakage.new_breaks`)."""
        return self.breakage.new_breaks()

    def check_diverged(self):
        """Raise FloatingPointError naming what diverged (the run stops with a clear message):
        the particles' loads, bending and state (warpfib/coupling.py, `Coupling.check`), then the
        fluid, whose non-finite cells one device pass counts."""
        if self.particles is not None:
            self.ib.check()
            if self.fiber is not None:
                self.fiber.check()
            self.coupling.check(self.steps, self.scene.domain)
        cells = self.fluid.nonfinite_cells()
        if cells:
            raise FloatingPointError(
                f"non-finite fluid populations in {cells} of {self.fluid.block.cells} cells at step {self.steps}"
            )
