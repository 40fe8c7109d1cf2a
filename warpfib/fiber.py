"""Bending of flexible cylinders, advanced on the device: the rod (default) or the paper's beam.

Every flexible cylinder is n segments of length h = l/n along its body x1 axis, the segments
the markers already use. The rigid body (warpfib/bodies.py) carries the frame; the bending lives
in that body frame, under the segment loads without their rigid-body part (kernels/fiber.py,
`body_loads`, the paper's Eqs. 1-2). The models, chosen by `particles.bending`:

"rod" (`RodModel`): a dynamic, geometrically exact, inextensible rod.
  Coordinates: per segment a lateral angle vector psi_s = (psi2, psi3); the segment tangent is
  t_s = (cos|psi|, sin|psi| psi/|psi|) and the segment is turned from e1 to t_s by the rotation
  vector (0, -psi3, psi2). Edges x_{j+1} = x_j + h t_j: inextensible by construction, exact for
  planar bending at any angle below pi. Free fibers: x_0 puts the mean of the segment centres
  on the body origin (the centre of mass); clamped fibers: x_0 = (-l/2, 0, 0), e1 at the clamp.
  Bending energy E = (EI/h) sum_j |psi_j - psi_{j-1}|^2 / 2 over the joints, plus the clamp joint
  (2 EI/h) |psi_0|^2 / 2 (half a segment from the clamp to the first centre): the discrete
  elastica, with a constant stiffness matrix K. Tip positions converge at O(h^2) to the elastica
  (tests/test_fiber.py).
  Loads: the paper's, the segment forces F_i (body frame, the rigid-body part removed) at the
  segment centres c_i; their virtual work gives
      Q_s = h (dt_s/dpsi_s)^T [F_s/2 + sum_{i>s} F_i - ((n - s - 1/2)/n) sum_i F_i]
  (the last term from the centroid condition, free fibers only, zero for balanced loads).
  Inertia: each segment a rigid cylinder of mass m_s = m/n and turning inertia
  J = m_s (d^2/16 + h^2/12), with the small-deflection mass matrix M0 = m_s h^2 A^T A + J I
  (c = h A psi: (A psi)_i = sum_{j<i} psi_j + psi_i/2, minus its mean for free fibers), the same
  n x n matrix for both lateral components. Without J the zig-zag of a free chain would move no
  centre and have no mass; with it the modes are those of a Rayleigh beam (Euler-Bernoulli's for
  slender fibers). In liquid the forcing that moves the markers also accelerates the fluid
  inside the segments, and the segment loads carry the reaction: as the free bodies do (Kempe &
  Froehlich 2012), a free rod adds to each segment's load the change of the fluid momentum
  measured inside it since the last step (kernels/fiber.py, `body_loads`), so the internal
  fluid does not add to the bending inertia: a free-free rod in liquid vibrates at the
  added-mass estimate, its own mass plus rho pi a^2 per length (tests/test_fiber.py). Its
  turning inertia about the segment centres is left in (J of the fluid inside: d^2/16 + h^2/12
  per unit mass, small beside the lateral m_s h^2 A^T A). Clamped rods keep it all: taken out,
  the d = 4 micro-channel fiber at chi = 0.1 (a 0.5-cell gap to the side walls) grew an
  oscillation across the channel and diverged.
  The explicit marker forcing acts on the segments like a damper of about twice
  their surface area (per step) which, for thin segments, outweighs them; as in the body update
  (Schwarz, Kempe & Froehlich 2015) the loads go through the virtual-mass filter
  F~ = (F' + beta F~_prev) / (1 + beta), beta = VIRTUAL_MASS/gamma: exact at rest, a lag of
  about beta steps. For a rigid body it equals C m_f a on both sides, lagged on the right; for
  the rod, whose stiffness is implicit, that lagged-acceleration form grows on stiff modes for
  beta > 1 (marginal at 1), while the filter is stable at any stiffness and holds an explicit
  damper D below 2 m (1 + 2 beta) (the characteristic roots of one mode). With dt = 1:
      (M0 + K) dpsi = Q(psi_n, F~) - K psi_n + M0 psi'_n,   psi'_{n+1} = dpsi,
  linearly implicit Euler, unconditionally stable in the bending stiffness; statics are exact
  (K psi = Q(psi), the elastica, at rest) and small-amplitude modes in vacuum (beta = 0) are
  those of the beam at O(h^2).
  Frame of a free fiber: frame . psi = 0 with frame = M0 1, the linearised mean-axis condition
  (the deformation is M0-orthogonal to the rigid turn psi = const): the deformation carries no
  angular momentum, the rigid body carries it all, and the free-free modes (first and second)
  are those of the beam (tests/test_fiber.py). The paper's w(-l/2) = w(l/2) (sum psi = 0)
  would fix the frame by the end chord instead: the same symmetric modes, but antisymmetric deformation would
  carry angular momentum the rigid body does not know of. Delta w is measured against the mean
  of the two ends, which no choice of frame changes; for free fibers the rod's linearisation
  gives the linear beam's edge deflections exactly, up to that rigid turn.
  So one constant (n, n + 1) matrix, the inverse of the constrained system, set up once in
  float64, serves every fiber and every step.
  Markers follow each segment's rigid motion, and their velocities include it (kernels/fiber.py,
  `rod_shape`): the bending is no longer quasistatic, dw/dt is in the no-slip condition.
  Range: the segments stay connected at any angle; what a coarse chain loses is the surface at a
  joint: turning by theta opens the markers on the outer side to s + (d/2) theta apart (s the
  marker spacing). A step counts in `open_joint_steps` when some joint turns more than
  2 (1 - s)/d, where that exceeds 1 cell, the spacing past which the scene warns (forcing).
  Left out, as in the paper: the couples of the marker forces about the segment centres (the
  markers' velocities include each segment's turn, their loads only its force), and the
  centripetal and Coriolis loads of the body's turn. The couples are kept out on purpose: the
  end caps' couples bend a settling fiber further than the paper's loads do, a model change
  beyond the paper that would need its own validation.

"paper" and "linear" (`LinearBeamModel`): the paper's linear quasistatic Euler-Bernoulli beam
  (§3.2), its small-deflection limit, under the same loads: load -> deflection through
  BeamOperator's fixed n x n matrix (Eqs. 3-4), the markers turned by arcsin of the edge slope
  (Fig. 3) and at rest in the body frame (§3.2, 3b). A step counts in `large_deflection_steps`
  when some |dw| > 0.1 d, beyond Eq. 4's small deflections.
  "paper" is the model as the paper ran it: every step's deflection is that step's quasistatic
  one, and a segment slope |dw_e/dx1| >= 1, where arcsin has no value, is clipped at 1 (the
  segment turned by pi/2 at most) and the step counted in `clipped_slope_steps`; the run goes on.
  "linear" relaxes toward each step's quasistatic solution, w += RELAXATION (w_qs - w): without
  it the start-up spike of the forcing bends soft cylinders (sigma <= 2 at d = 12) far at
  once; a quasistatic beam has no time scale of its own, so the filter lends it one. A slope of
  1 stops a "linear" run (far outside the model).

Each step is two launches (the model's step, then its shape), one thread a fiber, and reads
nothing back; a rod in a scene with contacts (`substeps` > 1) takes its filtered fluid load once
a step (`load`) and bends under it plus the contacts of each contact sub-step (`substep`, the
implicit step with dt = 1/substeps: M0/dt^2 + K; the contacts unfiltered, as the body update
takes them); `observables`, `state` and `check` read the device at output time only.

Bending strain (`joint_strain`, at outputs, from the edge points the outputs read anyway): at
joint j, the edge between segments j - 1 and j, eps_j = kappa_j d/2 with kappa_j = theta_j / h,
theta_j the angle the segments turn there: for the rod the angle between their chords, for the
linear beams, whose geometry is linear, the change of their edge slopes (the discrete second
derivative of the edge deflections, that angle at small deflections). A cantilever's clamp is
joint 0: there the first segment turns from the clamped direction e1 over half a segment,
kappa_0 = 2 theta_0 / h, the clamp joint of the rod's bending energy. Free ends carry none.
"""

import numpy as np
import warp as wp

from warpfib.beam import MIN_SEGMENTS, BeamOperator
from warpfib.bodies import segment_ranges
from warpfib.kernels import fiber as kernels

MODELS = ("rod", "linear", "paper")
# The rod's virtual-mass coefficient C (beta = C/gamma, module docstring). The filter is stable
# for any C and holds the explicit forcing below 2 m (1 + 2 beta); with C = 1, the body
# update's, the d = 4 micro-channel fiber at chi = 0.1 jittered once its joints opened, with
# C = 4 it settles. It lags the loads by about beta steps, against the hundreds to thousands
# of steps a fiber takes to bend.
VIRTUAL_MASS = 4.0
RELAXATION = 0.05  # linear beam: the fraction of the way to the quasistatic deflection a step goes
SMALL_DEFLECTION = 0.1  # linear beam: |dw| / d beyond which Eq. 4 does not hold
NEVER = -2  # rod: the step of a fiber's last internal momentum before any (never the last step)
CLIPPED_KEY = "clipped_slope_steps"  # linear beams: the series of steps with a slope clipped at 1
STRAIN_PERCENTILES = (50.0, 90.0, 99.0, 100.0)  # of the fibers' largest joint strains, per output


def initial_flags() -> np.ndarray:
    """The flags of a fresh stage (kernels/fiber.py): no bad step, nothing counted."""
    flags = np.zeros(kernels.FLAGS, dtype=np.int32)
    flags[[kernels.NONFINITE, kernels.STEEP]] = kernels.NO_STEP
    flags[[kernels.COUNTED, kernels.CLIP_COUNTED]] = -1
    return flags


class FiberModel:
    """What both models share: the loads in, the bent shape out, the flags, the outputs.

    n_bodies fibers of n_segments segments, length, diameter and mass each; clamped: all are
    cantilevers clamped at body x1 = -l/2; gravity: (n_bodies,) vec3d device array of the net
    gravity; base_radius: (n_bodies,) straight contact capsule radii; capsule_radius: the device
    array the bent capsule radii go to (the contacts'), or None; clock: the device's step count
    (a one-int array, kernels/clock.py), the step the flags record [one of its own, at 0].
    segments: the fibers' ranges of the run's segments (kernels/bodies.py `Segments`), each of
    at most n_segments of the template's (length / n_segments long) [n_segments each, one
    after another]: a fiber of c segments is l_c = c l / n_segments long and weighs c m /
    n_segments.
    """

    out_of_range: str = ""  # series key of the steps counted in kernels.fiber.OUT_OF_RANGE
    out_of_range_means: str = ""  # what such a step is, for the warning
    takes_inside: bool = False  # whether `step` takes the fluid momentum inside the segments
    substeps: int = 1  # contact sub-steps a step bends in (RodModel.substep); 1: all in `step`

    def __init__(
        self,
        n_bodies,
        n_segments,
        length,
        diameter,
        mass,
        clamped,
        gravity,
        base_radius,
        capsule_radius=None,
        device=None,
        clock=None,
        segments=None,
    ):
        self.device = d = wp.get_device(device)
        self.clock = wp.zeros(1, dtype=int, device=d) if clock is None else clock
        self.n_bodies, self.n_segments = int(n_bodies), int(n_segments)
        self.length, self.diameter, self.clamped = float(length), float(diameter), bool(clamped)
        self.mass = float(mass)  # of a whole fiber
        n = self.n_segments
        if segments is None:
            segments = segment_ranges(np.full(self.n_bodies, n), d)
        first, counts = segments.first.numpy(), segments.count.numpy()
        if counts.max() > n:
            raise ValueError(f"segments: a fiber of {counts.max()} segments; the template has {n}")
        per_segment = int((first + counts).max())
        per_edge = per_segment + self.n_bodies  # each fiber's end edge after the segments' lower ones
        g = self.geometry = kernels.Geometry()
        g.n, g.length, g.segments, g.end_edges = n, self.length, segments, per_segment
        g.clamped = wp.full(self.n_bodies, int(clamped), dtype=int, device=d)  # per slot: a break frees a fragment
        # per count c (index c; the template's n exactly as given)
        count = np.arange(n + 1)
        lengths = np.where(count == n, self.length, count * (self.length / n))
        masses = np.where(count == n, float(mass), count * (float(mass) / n))
        inertias = masses * lengths**2 / 12.0 * (1.0 - 1.0 / np.maximum(count, 1) ** 2)
        g.lengths, g.masses, g.line_inertias = (
            wp.array(a, dtype=wp.float64, device=d) for a in (lengths, masses, inertias)
        )
        loads = self.loads = kernels.Loads()
        loads.contact = wp.zeros(0, dtype=wp.vec3, device=d)
        loads.touching = 0
        loads.gravity = gravity
        loads.body = wp.zeros(per_segment, dtype=wp.vec3d, device=d)
        loads.measured = 0
        loads.inside = wp.zeros((0, 4), dtype=wp.int64, device=d)
        loads.inside_previous = wp.zeros(0, dtype=wp.vec3d, device=d)
        loads.inside_step = wp.zeros(0, dtype=int, device=d)
        shape = self.shape = kernels.Shape()
        shape.offset = wp.zeros(per_segment, dtype=wp.vec3, device=d)
        shape.quat = wp.zeros(per_segment, dtype=wp.quat, device=d)
        shape.velocity = wp.zeros(per_segment, dtype=wp.vec3, device=d)
        shape.omega = wp.zeros(per_segment, dtype=wp.vec3, device=d)
        shape.edge = wp.zeros(per_edge, dtype=wp.vec3d, device=d)
        shape.base_radius = wp.array(
            np.broadcast_to(base_radius, (self.n_bodies,)).astype(np.float32), dtype=float, device=d
        )
        if capsule_radius is None:
            capsule_radius = wp.zeros(self.n_bodies, dtype=float, device=d)
        shape.capsule_radius = capsule_radius
        self.flags = wp.array(initial_flags(), dtype=int, device=d)

    def step(
        self, fluid_force: wp.array, contact_force: wp.array | None, quat: wp.array, inside: wp.array | None = None
    ):
        """Advance all fibers under this step's segment forces (world frame, fluid and, unless
        None, contacts) measured with the body quaternions `quat`, and shape them anew. inside:
        the fluid momentum in each segment (InternalMomentum.segment_linear), for models that
        take it (`takes_inside`), or None."""
        loads = self.loads
        loads.fluid, loads.quat = fluid_force, quat
        loads.touching = int(contact_force is not None)
        if contact_force is not None:
            loads.contact = contact_force
        if inside is not None:
            if not self.takes_inside:
                raise ValueError(f"{type(self).__name__} has no inertia: it takes no internal momentum")
            loads.measured, loads.inside = 1, inside
        self._advance()
        self._shape(count=True)

    def ranges(self) -> tuple:
        """(first, count) per body slot, host copies of the device's (a break changes them)."""
        segments = self.geometry.segments
        return segments.first.numpy().copy(), segments.count.numpy().copy()

    def reshape(self):
        """The shape anew from the model's state (after a break rewrote it: warpfib/breakage.py)."""
        self._shape(count=False)

    def fiber_edges(self) -> list:
        """Per body slot its body-frame centreline points at its segment edges (c + 1, 3), float64
        (an empty slot's: none)."""
        edge, ends = self.shape.edge.numpy(), self.geometry.end_edges
        return [
            np.concatenate([edge[first : first + count], edge[ends + b : ends + b + 1]]) if count else np.zeros((0, 3))
            for b, (first, count) in enumerate(zip(*self.ranges()))
        ]

    def edges(self) -> np.ndarray:
        """Body-frame centreline points at the segment edges (slots, n_s + 1, 3), float64; the rows
        past a shorter body's c + 1 edges (a fragment's, warpfib/breakage.py) and empty slots NaN."""
        out = np.full((self.n_bodies, self.n_segments + 1, 3), np.nan)
        for b, points in enumerate(self.fiber_edges()):
            out[b, : len(points)] = points
        return out

    def joint_strain(self, edges: np.ndarray | None = None) -> np.ndarray:
        """Bending strain kappa d/2 at each joint j = 0 ... n_s, the edges (slots, n_s + 1); joint 0
        a cantilever's clamp, free ends 0 (module docstring), NaN past a shorter body's last
        edge. edges: `edges()`, unless given."""
        edges = self.edges() if edges is None else edges
        counts = np.sum(~np.isnan(edges[..., 0]), axis=1) - 1  # segments per slot (-1: empty)
        h = self.length / self.n_segments
        turns = self._segment_turns(edges)
        curvature = np.zeros(edges.shape[:2])
        curvature[:, 1:-1] = turns[:, 1:] / h
        clamped = self.geometry.clamped.numpy()[: len(edges)] != 0
        curvature[clamped, 0] = turns[clamped, 0] / (0.5 * h)
        joints = np.arange(edges.shape[1])
        curvature[joints[None, :] == counts[:, None]] = 0.0  # a free end
        curvature[joints[None, :] > counts[:, None]] = np.nan
        return 0.5 * self.diameter * curvature

    def observables(self) -> dict:
        """Series entries: nodal lateral deflections (n, n_s, 2), the last step's lateral loads per
        length (n, n_s, 2; the rod bends under them filtered), dw/d = (middle edge - mean of the end edges) / d both components, |dw|/d, the steps out
        of the model's range, for clamped fibers the tip's lateral position / l, and the bending
        strain: per fiber its largest joint strain and that joint (`joint_strain`; the first of the
        largest, 0 for a straight fiber), and the STRAIN_PERCENTILES of those over the fibers.
        One row a body slot: past a shorter body's segments (a fragment's) NaN, an empty slot's
        NaN and strain 0 (the percentiles are over the bodies held)."""
        edges = self.edges()
        strain = np.nan_to_num(self.joint_strain(edges), nan=0.0)
        largest = strain.max(axis=1)
        first, counts = self.ranges()
        held = counts > 0
        rows = np.arange(len(edges))
        middle = 0.5 * (edges[rows, counts // 2] + edges[rows, (counts + 1) // 2])
        end = edges[rows, counts]
        delta = (middle - 0.5 * (edges[:, 0] + end))[:, 1:]
        h = self.length / self.n_segments
        load = np.full((self.n_bodies, self.n_segments, 2), np.nan)
        body = self.loads.body.numpy()
        for b in np.flatnonzero(held):
            load[b, : counts[b]] = body[first[b] : first[b] + counts[b], 1:] / h
        row = {
            "deflection": self.deflection(),
            "bending_load": load,
            "delta_w": delta / self.diameter,
            "delta_w_magnitude": np.linalg.norm(delta, axis=-1) / self.diameter,
            self.out_of_range: np.int64(self.flags.numpy()[kernels.OUT_OF_RANGE]),
            "bending_strain_max": largest,
            "bending_strain_joint": strain.argmax(axis=1).astype(np.int64),
            "bending_strain_percentiles": np.percentile(largest[held], STRAIN_PERCENTILES),
        }
        if self.clamped:
            row["tip_deflection"] = end[:, 1:] / self.length
        return row

    def state(self) -> dict:
        """The model's evolving arrays and the flags, host copies (checkpoint keys bending/...)."""
        arrays = {f"bending/{key}": array.numpy().copy() for key, array in self._state_arrays().items()}
        return arrays | {"bending/flags": self.flags.numpy().copy()}

    def load_state(self, state: dict):
        """Resume from `state`; a checkpoint written before the clip counters and the rod's
        fluid inside existed resumes with those counted from zero and measured afresh."""
        arrays = self._state_arrays()
        fresh = (
            {"inside": np.zeros((len(arrays["inside"]), 3)), "inside_step": np.full(self.n_bodies, NEVER)}
            if "inside" in arrays
            else {}
        )
        for key, array in arrays.items():
            name = f"bending/{key}"
            array.assign(state[name] if name in state or key not in fresh else fresh[key])
        flags = np.asarray(state["bending/flags"])
        self.flags.assign(np.concatenate([flags, initial_flags()[len(flags) :]]).astype(np.int32))
        self._shape(count=False)

    def check(self):
        """Raise FloatingPointError naming the first step whose bending went wrong."""
        flags = self.flags.numpy()
        if flags[kernels.NONFINITE] != kernels.NO_STEP:
            raise FloatingPointError(f"non-finite bending load on a particle at step {flags[kernels.NONFINITE]}")

    def warning(self) -> str | None:
        """One line for the end of a run, or None: how many steps left the model's range."""
        steps = int(self.flags.numpy()[kernels.OUT_OF_RANGE])
        return f"in {steps} steps {self.out_of_range_means} (series: {self.out_of_range})" if steps else None


class RodModel(FiberModel):
    """The rod of the module docstring. bending_stiffness EI, beta = C/gamma (0 in vacuum),
    marker_spacing s (for the joint limit 2 (1 - s)/d); substeps: 1, the whole step in `step`,
    or the contact sub-steps of a step (`load` once, then `substep` that many times)."""

    out_of_range = "open_joint_steps"
    takes_inside = True

    def __init__(self, *shared, bending_stiffness, beta, marker_spacing, substeps=1, **options):
        """shared, options: FiberModel's arguments."""
        super().__init__(*shared, **options)
        d, n = self.device, self.n_segments
        h = self.length / n
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps = {substeps!r} is not allowed; give a whole number >= 1")
        self.substeps = substeps
        self.joint_limit = max(0.0, 2.0 * (1.0 - marker_spacing) / self.diameter)
        rod = self.rod = kernels.Rod()
        rod.stiffness = bending_stiffness / h
        rod.clamp_stiffness = 2.0 * bending_stiffness / h
        rod.segment_mass = self.mass / n
        rod.segment_inertia = self.mass / n * (self.diameter**2 / 16.0 + h**2 / 12.0)
        rod.beta = float(beta)
        rod.dt = 1.0 / substeps
        rod.joint_limit = self.joint_limit
        # per end kind (free, clamped: a clamped fiber's cut-off fragment is free) and count
        # c = 1 ... n its operator, rows kind n (n + 1) / 2 + c (c - 1) / 2 on (the template's n: l as given)
        operators = [
            rod_operator(
                c,
                self.length if c == n else c * h,
                bending_stiffness,
                rod.segment_mass * substeps**2,
                rod.segment_inertia * substeps**2,
                clamped_end,
            )
            for clamped_end in (False, True)
            for c in range(1, n + 1)
        ]
        block_rows = n * (n + 1) // 2
        solve = np.zeros((2 * block_rows, n + 1))
        starts = [kind * block_rows + c * (c - 1) // 2 for kind in (0, 1) for c in range(n + 1)]
        for (block, _), start in zip(operators, [r for i, r in enumerate(starts) if i % (n + 1)]):
            solve[start : start + len(block), : len(block) + 1] = block
        rod.solve = wp.array(solve, dtype=wp.float64, device=d)
        rod.frame = wp.array(np.concatenate([frame for _, frame in operators]), dtype=wp.float64, device=d)
        rod.solve_row = wp.array(starts, dtype=int, device=d)
        state = self.rod_state = kernels.RodState()
        per_segment = self.geometry.end_edges
        state.angle = wp.zeros(per_segment, dtype=wp.vec2d, device=d)
        state.rate = wp.zeros(per_segment, dtype=wp.vec2d, device=d)
        state.load = wp.zeros(per_segment, dtype=wp.vec3d, device=d)
        self._work = wp.zeros(per_segment + self.n_bodies, dtype=wp.vec2d, device=d)  # as the edges
        self.loads.inside_previous = wp.zeros(per_segment, dtype=wp.vec3d, device=d)
        self.loads.inside_step = wp.full(self.n_bodies, NEVER, dtype=int, device=d)
        self.out_of_range_means = (
            f"some cylinder joint turned more than {self.joint_limit:.3g} rad: the markers on "
            "its outer side were more than 1 cell apart"
        )
        self._shape(count=False)

    def _state_arrays(self) -> dict:
        s, loads = self.rod_state, self.loads
        return {
            "angle": s.angle,
            "rate": s.rate,
            "load": s.load,
            "inside": loads.inside_previous,
            "inside_step": loads.inside_step,
        }

    def _advance(self):
        if self.substeps != 1:
            raise ValueError(f"this rod takes its steps in {self.substeps} sub-steps: call load, then substep")
        wp.launch(
            kernels.rod_step,
            self.n_bodies,
            [self.geometry, self.rod, self.loads, self.rod_state, self._work, self.clock, self.flags],
            device=self.device,
        )

    def load(self, fluid_force: wp.array, quat: wp.array, inside: wp.array | None = None):
        """The step's filtered load of the fluid (world-frame segment forces measured with the body
        quaternions `quat`; inside as in `step`), which every sub-step of the step bends under."""
        self.loads.fluid, self.loads.quat, self.loads.touching = fluid_force, quat, 0
        if inside is not None:
            self.loads.measured, self.loads.inside = 1, inside
        wp.launch(
            kernels.rod_load,
            self.n_bodies,
            [self.geometry, self.rod, self.loads, self.rod_state, self.clock, self.flags],
            device=self.device,
        )

    def substep(self, contact_force: wp.array, quat: wp.array):
        """One contact sub-step (1/substeps of a step): the step's filtered load plus the contacts'
        segment forces now (world frame, with the bodies' quaternions now), and the shape anew."""
        self.loads.contact, self.loads.quat = contact_force, quat
        wp.launch(
            kernels.rod_substep,
            self.n_bodies,
            [self.geometry, self.rod, self.loads, self.rod_state, self._work, self.clock, self.flags],
            device=self.device,
        )
        self._shape(count=True)

    def _shape(self, count: bool):
        wp.launch(kernels.rod_shape, self.n_bodies, [self.geometry, self.rod_state, self.shape], device=self.device)

    def _segment_turns(self, edges: np.ndarray) -> np.ndarray:
        """(n, n_s): the angle between each segment's chord and the one before, segment 0's
        against e1 (the clamped direction)."""
        chords = np.diff(edges, axis=1)
        before = np.concatenate([np.broadcast_to([1.0, 0.0, 0.0], (self.n_bodies, 1, 3)), chords[:, :-1]], axis=1)
        across = np.linalg.norm(np.cross(before, chords), axis=-1)
        return np.arctan2(across, np.sum(before * chords, axis=-1))

    def deflection(self) -> np.ndarray:
        """Lateral positions of the segment centres (n, n_s, 2)."""
        edges = self.edges()
        return 0.5 * (edges[:, 1:, 1:] + edges[:, :-1, 1:])


class LinearBeamModel(FiberModel):
    """The linear quasistatic beam of the module docstring, EI = bending_stiffness: the paper's
    as it ran it (paper = True: the quasistatic deflection of every step, slopes clipped and
    counted) or relaxed and stopped at a slope of 1 (paper = False)."""

    out_of_range = "large_deflection_steps"
    out_of_range_means = (
        f"a cylinder bent beyond the small-deflection range (|dw| > {SMALL_DEFLECTION:g} d) where "
        "the linear beam model holds"
    )

    def __init__(self, *shared, bending_stiffness, paper=False, **options):
        """shared, options: FiberModel's arguments."""
        super().__init__(*shared, **options)
        d, n = self.device, self.n_segments
        self.paper = bool(paper)
        # per count c = 1 ... n its operators (the template's n: l as given); fewer than
        # MIN_SEGMENTS do not bend (zero response)
        response = np.zeros((n * (n + 1) // 2, n))
        edge_map = np.zeros(((n + 1) * (n + 2) // 2 - 1, n))
        for c in range(MIN_SEGMENTS, n + 1):
            operator = BeamOperator(
                c, self.length if c == n else c * (self.length / n), "clamped" if self.clamped else "free"
            )
            rows, edges = c * (c - 1) // 2, (c + 1) * c // 2 - 1
            response[rows : rows + c, :c] = operator.response / (bending_stiffness * operator.segment_length)
            edge_map[edges : edges + c + 1, :c] = operator.edge_map
        beam = self.beam = kernels.Linear()
        beam.response = wp.array(response, dtype=wp.float64, device=d)
        beam.edge_map = wp.array(edge_map, dtype=wp.float64, device=d)
        beam.response_row = wp.array([c * (c - 1) // 2 for c in range(n + 1)], dtype=int, device=d)
        beam.edge_row = wp.array([(c + 1) * c // 2 - 1 for c in range(n + 1)], dtype=int, device=d)
        beam.relaxation = 1.0 if self.paper else RELAXATION
        beam.deflection_limit = SMALL_DEFLECTION * self.diameter
        self._deflection = wp.zeros(self.geometry.end_edges, dtype=wp.vec2d, device=d)
        self._shape(count=False)

    def _state_arrays(self) -> dict:
        return {"deflection": self._deflection}

    def _advance(self):
        wp.launch(
            kernels.linear_step,
            self.n_bodies,
            [self.geometry, self.beam, self.loads, self._deflection, self.clock, self.flags],
            device=self.device,
        )

    def _shape(self, count: bool):
        wp.launch(
            kernels.linear_shape,
            self.n_bodies,
            [self.geometry, self.beam, self._deflection, self.shape, self.clock, int(count), self.flags],
            device=self.device,
        )

    def _segment_turns(self, edges: np.ndarray) -> np.ndarray:
        """(n, n_s): the change of each segment's lateral slope from the one before, segment 0's
        from the clamped direction's (zero slope)."""
        slopes = np.diff(edges[..., 1:], axis=1) / (self.length / self.n_segments)
        before = np.concatenate([np.zeros((self.n_bodies, 1, 2)), slopes[:, :-1]], axis=1)
        return np.linalg.norm(slopes - before, axis=-1)

    def deflection(self) -> np.ndarray:
        """Nodal deflections w (n, n_s, 2), the beam's unknowns."""
        return self._deflection.numpy().reshape(self.n_bodies, self.n_segments, 2).copy()

    def observables(self) -> dict:
        """FiberModel's, and the steps in which some segment slope was clipped at 1."""
        return super().observables() | {CLIPPED_KEY: np.int64(self.flags.numpy()[kernels.CLIPPED])}

    def check(self):
        """FiberModel's; the relaxed beam (paper = False) also stops at the first slope of 1."""
        super().check()
        steep = self.flags.numpy()[kernels.STEEP]
        if not self.paper and steep != kernels.NO_STEP:
            raise FloatingPointError(
                f"bending at step {steep}: a segment slope |dw_e|/dx1 reached 1, far beyond the linear beam's small "
                'deflections; stiffen the cylinders (larger sigma), use particles.bending = "paper" (slopes clipped '
                'at 1) or "rod"'
            )

    def warning(self) -> str | None:
        """FiberModel's line and, if any, how many steps had a slope clipped at 1."""
        lines = [super().warning()]
        clipped = int(self.flags.numpy()[kernels.CLIPPED])
        if clipped:
            lines.append(
                f"in {clipped} steps a cylinder segment's slope |dw_e|/dx1 reached 1 and was clipped there "
                f"(series: {CLIPPED_KEY})"
            )
        return "; ".join(line for line in lines if line) or None


def rod_operator(
    n: int, length: float, bending_stiffness: float, segment_mass: float, segment_inertia: float, clamped: bool
):
    """(solve (n, n + 1), frame (n,)) of the rod update, float64: dpsi = solve . [rhs, -frame . psi].

    The system matrix is M0 + K (module docstring; a sub-step of dt lattice steps passes the
    masses times 1/dt^2, the system M0/dt^2 + K of kernels/fiber.py); a free fiber adds the frame
    condition frame . psi = 0 through a Lagrange multiplier (the last row and column of the
    inverted block matrix); a clamped one has no frame condition (last column and frame zero)."""
    h = length / n
    a = np.tril(np.ones((n, n)), -1) + 0.5 * np.eye(n)
    if not clamped:
        a -= a.mean(axis=0)
    mass = segment_mass * h**2 * a.T @ a + segment_inertia * np.eye(n)
    joints = np.diff(np.eye(n), axis=0)  # psi_j - psi_{j-1}
    stiffness = bending_stiffness / h * joints.T @ joints
    if clamped:
        stiffness[0, 0] += 2.0 * bending_stiffness / h
    system = mass + stiffness
    if clamped:
        return np.column_stack([np.linalg.inv(system), np.zeros(n)]), np.zeros(n)
    frame = mass.sum(axis=1)  # M0 1: the rigid turn's momentum
    frame /= np.linalg.norm(frame)
    block = np.zeros((n + 1, n + 1))
    block[:n, :n], block[:n, n], block[n, :n] = system, frame, frame
    return np.linalg.inv(block)[:n], frame
