"""Marker contacts between bodies, walls and an obstacle: host side of `warpfib.kernels.contact`.

Forces follow Derksen (2020) Table 2; the kernel module's docstring defines delta, delta_x and
the relative velocities. One `compute()` per step, after the markers are placed:

  1. pre-check (one small kernel, a thread per capsule pair): each body's bounding capsule
     against every other capsule and the walls, giving each body its list of neighbour capsules;
     the host reads three counts back and launches nothing more if nothing is near;
  2. if a body is near another body or the obstacle: the markers whose true-surface point lies
     within reach of a neighbour's capsule are selected (only they can be in a pair: a partner's
     point lies inside its own capsule); a hash grid (cell = reach) of their points, rebuilt
     each step; they (and the selected obstacle markers) query it and append pairs within reach
     to a preallocated list; then one thread a pair adds equal and opposite forces;
  3. if a body is near a wall: one thread a marker of those bodies, against each wall face.

Pair list overflow: the kernel keeps counting past the capacity, the host reads the count, grows
the list to fit and repeats the search in the same step, so no pair is ever dropped. Growth
stops at `max_capacity`; beyond it `ContactOverflowError` says so.

Outputs (world frame, zero in a step where nothing touches): per particle marker force and
torque (about its body's centre; the force acts at the pair's contact point), per obstacle
marker force and torque (about `Obstacle.centre`), both in fixed point (`marker_loads()` reads
them), and their sums over contiguous marker ranges (segments) and over the obstacle.
"""

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from warpfib.kernels import contact, fixed_point
from warpfib.kernels.lattice import FACES
from warpfib.markers import MarkerSet
from warpfib.scene import ContactSettings

BLOCK = 128  # threads a block for the pair/wall kernels and the range sums (1 on CPU)
CHUNK = 1024  # pairs or markers a block: one atomic per block and counter
PAIRS_PER_MARKER = 32  # default max_capacity per marker: a marker faces ~16 within reach on one surface


class ContactOverflowError(RuntimeError):
    """More marker pairs than the pair list may hold."""


@dataclass(frozen=True, eq=False)  # arrays inside: compare by identity
class Obstacle:
    """Markers of a body that contacts never move (the impeller); the reaction on it is recorded.

    position, normal, velocity: (M,) wp.vec3 world-frame device arrays that their owner updates
    in place before each `Contacts.compute`. centre: the point obstacle torques are about.
    capsule: ((ax, ay, az), (bx, by, bz), radius), an axis segment and radius that enclose the
    obstacle's true surface at all times. retraction: as for the particle markers.
    """

    position: wp.array
    normal: wp.array
    velocity: wp.array
    centre: tuple
    capsule: tuple
    retraction: float

    @property
    def count(self) -> int:
        return self.position.shape[0]


@dataclass(frozen=True)
class ContactDiagnostics:
    """pairs: marker pairs within reach, last step; active_pairs, wall_contacts: those with a
    non-zero force, last step; smallest_gap: the smallest normal distance delta of a contact
    with a force (< 0: overlap; inf if none) and largest_force: the largest |F| of one contact,
    both since the previous read; closest_distance: the smallest distance between the two
    true-surface points of a contact with a force (to a wall: its distance), since the previous
    read (delta can be negative for points that are not close, e.g. rim markers).
    """

    pairs: int
    active_pairs: int
    wall_contacts: int
    smallest_gap: float
    largest_force: float
    closest_distance: float


def template_capsule(template, retraction: float) -> tuple:
    """(half length, radius) of a capsule along body x, centred on the body origin, enclosing the
    template's true-surface points p + r n: the smallest radius, then the shortest segment."""
    p = template.positions.astype(np.float64) + retraction * template.normals
    rho2 = p[:, 1] ** 2 + p[:, 2] ** 2
    radius = math.sqrt(rho2.max())
    half = np.abs(p[:, 0]) - np.sqrt(np.maximum(radius**2 - rho2, 0.0))
    return max(0.0, float(half.max())), radius


class Contacts:
    """Contact forces on the markers of a `MarkerSet` (body-major), allocated once.

    size: (nx, ny, nz) cells; periodic: three bools, walls are the planes of the other faces.
    retraction: how far the markers sit inside the true surface (simulation.RETRACTION).
    settings: Table 2 coefficients (scene [contacts]); whether to build contacts at all is the
    caller's choice (settings.enabled is not read here). obstacle: optional `Obstacle`, body
    index n_bodies. capsule_margin: extra capsule radius per body (scalar or (n_bodies,)) for
    markers that bending moves off the rigid template; `set_capsule_margin` updates it.
    segment_start: (n_ranges + 1,) marker ranges for `segment_force`/`segment_torque`
    [one range per body]. capacity: initial pair list length [max(1024, n_markers)];
    max_capacity: the most it may grow to [PAIRS_PER_MARKER * n_markers]. skin: cells added to
    the search reach so that `compute(search=False)` may reuse the pairs while no two markers
    have closed in by more than the skin since the search (a Verlet list) [0].
    """

    def __init__(
        self,
        markers: MarkerSet,
        size,
        periodic,
        retraction: float,
        settings: ContactSettings = ContactSettings(),
        obstacle: Obstacle | None = None,
        capsule_margin=0.0,
        segment_start=None,
        capacity: int | None = None,
        max_capacity: int | None = None,
        skin: float = 0.0,
    ):
        if not (math.isfinite(skin) and skin >= 0.0):
            raise ValueError(f"skin = {skin} is not allowed; give cells >= 0")
        force_reach = math.hypot(settings.delta_d, settings.lam)  # no pair has a force beyond it
        self.reach = force_reach + skin  # of the search
        size = np.asarray(size, dtype=np.float64)
        periodic = tuple(bool(p) for p in periodic)
        for axis, n, wrap in zip("xyz", size, periodic):
            if wrap and n <= 2.0 * self.reach:
                raise ValueError(
                    f"the periodic {axis} axis has {n:g} cells; contacts need more than 2 reach = {2 * self.reach:.3g}"
                )
        self.markers, self.obstacle = markers, obstacle
        self.device = d = markers.device
        self.n_bodies, self.n_markers = markers.n_bodies, markers.n_markers
        self.obstacle_body = self.n_bodies  # the obstacle's index in the pre-check's capsules

        self.law = contact.ContactLaw()
        for name in ("k", "delta0", "lam", "kn", "delta_d", "delta_sat", "kt"):
            setattr(self.law, name, float(getattr(settings, name)))
        self.law.reach = force_reach
        self.domain = contact.ContactDomain()
        self.domain.size = wp.vec3(*size)
        self.domain.periodic = wp.vec3i(*(int(p) for p in periodic))
        self.domain.reach = self.reach
        self._build_capsules(retraction, capsule_margin)

        # capsules within reach of each capsule (bodies, then the obstacle), and the walls'
        self.neighbours = wp.zeros((self.n_bodies + 1, contact.MAX_NEIGHBOURS), dtype=wp.int32, device=d)
        self.neighbour_count = wp.zeros(self.n_bodies + 1, dtype=wp.int32, device=d)
        self.near_wall = wp.zeros(self.n_bodies, dtype=wp.int32, device=d)
        self.near = wp.zeros(self.n_bodies, dtype=wp.int32, device=d)  # per body: anything within reach
        self.counts = wp.zeros(contact.COUNTERS, dtype=wp.int32, device=d)
        self.extremes = wp.array([contact.BIG, 0.0, contact.BIG], dtype=float, device=d)

        self.force = wp.zeros((self.n_markers, 3), dtype=wp.int64, device=d)  # fixed point: marker_loads()
        self.torque = wp.zeros((self.n_markers, 3), dtype=wp.int64, device=d)
        self.particles = _surface_markers(markers.position, markers.normal, markers.velocity, markers.body, retraction,
                                          self.force, self.torque)  # fmt: skip
        # markers that may be in a pair this step, with their true-surface points
        self.selected = wp.zeros(self.n_markers, dtype=wp.int32, device=d)
        self.surface = wp.zeros(self.n_markers, dtype=wp.vec3, device=d)
        self.n_selected = wp.zeros(1, dtype=wp.int32, device=d)
        self._build_obstacle()

        self.grid = wp.HashGrid(*(max(3, math.ceil(extent / self.reach)) for extent in size), device=d)
        self.capacity = int(capacity or max(1024, self.n_markers))
        self.max_capacity = int(max_capacity or max(self.capacity, PAIRS_PER_MARKER * self.n_markers))
        if self.capacity > self.max_capacity:
            raise ValueError(f"capacity = {self.capacity} is more than max_capacity = {self.max_capacity}")
        self.pairs = wp.zeros(self.capacity, dtype=wp.vec2i, device=d)
        self.pair_count = wp.zeros(1, dtype=wp.int32, device=d)
        self.n_pairs = 0

        if segment_start is None:
            segment_start = np.append(markers.offsets.numpy(), self.n_markers)
        self.segment_start = wp.array(np.asarray(segment_start, np.int32), dtype=wp.int32, device=d)
        self.segment_force = wp.zeros(self.segment_start.shape[0] - 1, dtype=wp.vec3, device=d)
        self.segment_torque = wp.zeros(self.segment_start.shape[0] - 1, dtype=wp.vec3, device=d)
        self._still_walls = wp.zeros(len(FACES), dtype=wp.vec3, device=d)
        self._outputs = (self.force, self.torque, self.obstacle_force, self.obstacle_torque, self.segment_force,
                         self.segment_torque, self.obstacle_total_force, self.obstacle_total_torque)  # fmt: skip
        self.touching = False  # whether the last search found anything near
        self._near_body = self._near_wall = False  # near what, at the last search
        self._loaded = False  # whether the output arrays may hold non-zero loads

    def _build_capsules(self, retraction, capsule_margin):
        capsules = np.zeros((self.n_bodies, 2))
        capsules[:, 1] = -contact.BIG  # a body without markers never comes near anything
        for index, template in self.markers.templates.items():
            capsules[index] = template_capsule(template, retraction)
        self._template_radius = capsules[:, 1]
        self.half_length = wp.array(capsules[:, 0].astype(np.float32), dtype=float, device=self.device)
        self.radius = wp.zeros(self.n_bodies, dtype=float, device=self.device)
        self.set_capsule_margin(capsule_margin)

    def _build_obstacle(self):
        """Obstacle markers, loads and capsule; with no obstacle, empty arrays the kernels never index."""
        o, d = self.obstacle, self.device
        m = 0 if o is None else o.count
        self.obstacle_force = wp.zeros((m, 3), dtype=wp.int64, device=d)  # fixed point: marker_loads()
        self.obstacle_torque = wp.zeros((m, 3), dtype=wp.int64, device=d)
        self.obstacle_total_force = wp.zeros(1, dtype=wp.vec3, device=d)
        self.obstacle_total_torque = wp.zeros(1, dtype=wp.vec3, device=d)
        self.obstacle_surface = wp.zeros(m, dtype=wp.vec3, device=d)
        self.obstacle_selected = wp.zeros(m, dtype=wp.int32, device=d)
        self._obstacle_range = wp.array([0, m], dtype=wp.int32, device=d)
        self._obstacle_capsule = contact.Capsule()
        self._obstacle_centre = wp.vec3()
        if o is None:
            empty = wp.zeros(0, dtype=wp.vec3, device=d)
            arrays = (empty, empty, empty, wp.zeros(0, dtype=wp.int32, device=d), 0.0)
        else:
            a, b, radius = o.capsule
            self._obstacle_capsule.a, self._obstacle_capsule.b = wp.vec3(*a), wp.vec3(*b)
            self._obstacle_capsule.radius = float(radius)
            self._obstacle_centre = wp.vec3(*o.centre)
            body = wp.full(m, self.obstacle_body, dtype=wp.int32, device=d)
            arrays = (o.position, o.normal, o.velocity, body, o.retraction)
        self._obstacle = _surface_markers(*arrays, self.obstacle_force, self.obstacle_torque)

    def set_capsule_margin(self, margin):
        """Extra capsule radius (cells, scalar or (n_bodies,)) enclosing the bodies' deformed markers."""
        margin = np.broadcast_to(np.asarray(margin, dtype=np.float64), (self.n_bodies,))
        if np.any(margin < 0.0) or not np.all(np.isfinite(margin)):
            raise ValueError("capsule_margin: give finite numbers of cells >= 0")
        self.radius.assign((self._template_radius + margin).astype(np.float32))

    def compute(self, body_pos: wp.array, body_quat: wp.array, wall_velocity: wp.array | None = None,
                search: bool = True) -> bool:  # fmt: skip
        """Contact loads of this step from the placed markers; True if anything came near.

        body_pos (vec3), body_quat (quat xyzw): per-body device arrays, as given to
        `MarkerSet.place`. wall_velocity: (6,) vec3 per face in FACES order (Fluid.wall_velocity)
        [walls at rest]. search=False: the forces of the last search's pairs and wall flags at
        the markers' new places (see skin).
        """
        d = self.device
        wall_velocity = self._still_walls if wall_velocity is None else wall_velocity
        if not search:
            if self.touching:
                self._forces(body_pos, wall_velocity)
            return self.touching
        self.counts.zero_()
        self.neighbour_count.zero_()
        n_capsules = self.n_bodies + (self.obstacle is not None)
        wp.launch(
            contact.flag_touching, (n_capsules, n_capsules),
            [body_pos, body_quat, self.half_length, self.radius, self._obstacle_capsule, n_capsules, self.domain,
             self.neighbours, self.neighbour_count, self.near_wall, self.counts],
            device=d,
        )  # fmt: skip
        counts = self.counts.numpy()  # the one read-back of a step where nothing is near
        near_body, near_wall, near_obstacle = (int(counts[k]) for k in (contact.NEAR_BODY, contact.NEAR_WALL,
                                                                          contact.NEAR_OBSTACLE))  # fmt: skip
        self.touching = bool(near_body or near_wall)
        self.n_pairs = 0
        if not self.touching:
            self._clear_outputs()
            return False
        self._near_body, self._near_wall = bool(near_body), bool(near_wall)
        wp.launch(contact.flag_bodies, self.n_bodies, [self.neighbour_count, self.near_wall, self.near], device=d)
        if near_body:
            self._find_pairs(body_pos, body_quat, bool(near_obstacle))
        self._forces(body_pos, wall_velocity)
        return True

    def _clear_outputs(self):
        if self._loaded:
            for array in self._outputs:
                array.zero_()
        self._loaded = False

    def _forces(self, body_pos, wall_velocity):
        """Table 2 forces of the listed pairs and flagged walls, and their range sums."""
        d = self.device
        self._clear_outputs()
        self._loaded = True
        self.counts.zero_()  # the active-contact counters count this evaluation only
        if self._near_body and self.n_pairs:
            wp.launch_tiled(
                contact.pair_forces, dim=[-(-self.n_pairs // CHUNK)],
                inputs=[self.pairs, self.n_pairs, CHUNK, self.particles, self._obstacle, body_pos,
                        self._obstacle_centre, self.law, self.domain, self.counts, self.extremes],
                block_dim=BLOCK, device=d,
            )  # fmt: skip
        if self._near_wall:
            wp.launch_tiled(
                contact.wall_forces, dim=[-(-self.n_markers // CHUNK)],
                inputs=[CHUNK, self.particles, self.near_wall, body_pos, wall_velocity, self.law, self.domain,
                        self.counts, self.extremes],
                block_dim=BLOCK, device=d,
            )  # fmt: skip
        self._sum_ranges()
        return True

    def _select(self, markers, body_pos, body_quat, selected, points) -> int:
        """Select the markers within reach of a neighbour capsule (kernel select_markers); their count."""
        self.n_selected.zero_()
        wp.launch(
            contact.select_markers, markers.body.shape[0],
            [markers, self.neighbours, self.neighbour_count, body_pos, body_quat, self.half_length, self.radius,
             self._obstacle_capsule, self.domain, self.n_selected, selected, points],
            device=self.device,
        )  # fmt: skip
        return int(self.n_selected.numpy()[0])

    def _find_pairs(self, body_pos, body_quat, near_obstacle: bool):
        """Fill the pair list, growing it until every pair within reach fits. Only selected
        markers go into the hash grid and query it: the pairs are the same, the grid smaller."""
        d = self.device
        n = self._select(self.particles, body_pos, body_quat, self.selected, self.surface)
        if n == 0:
            return
        points = self.surface[:n]
        self.grid.build(points, self.reach)
        queries = [(points, self.selected, self.markers.body, 0)]
        if near_obstacle:
            m = self._select(self._obstacle, body_pos, body_quat, self.obstacle_selected, self.obstacle_surface)
            if m:
                queries.append((self.obstacle_surface[:m], self.obstacle_selected, self._obstacle.body, 1))
        while True:
            self.pair_count.zero_()
            for query_points, query_markers, query_body, from_obstacle in queries:
                wp.launch(
                    contact.find_pairs, query_points.shape[0],
                    [self.grid.id, points, self.selected, self.markers.body, query_points, query_markers, query_body,
                     from_obstacle, self.domain, self.pairs, self.pair_count],
                    device=d,
                )  # fmt: skip
            found = int(self.pair_count.numpy()[0])
            if found <= self.capacity:
                self.n_pairs = found
                return
            if found > self.max_capacity:
                raise ContactOverflowError(
                    f"{found} marker pairs lie within {self.reach:.3g} cells of each other, more than "
                    f"max_capacity = {self.max_capacity}: bodies overlap deeply (check the time step and contact "
                    "stiffness) or raise max_capacity"
                )
            self.capacity = min(self.max_capacity, max(found + found // 4, 2 * self.capacity))
            self.pairs = wp.zeros(self.capacity, dtype=wp.vec2i, device=d)

    def _sum_ranges(self):
        ranges = [(self.segment_start, self.force, self.torque, self.segment_force, self.segment_torque)]
        if self.obstacle is not None:
            ranges.append((self._obstacle_range, self.obstacle_force, self.obstacle_torque, self.obstacle_total_force,
                           self.obstacle_total_torque))  # fmt: skip
        for start, force, torque, out_force, out_torque in ranges:
            wp.launch_tiled(
                contact.range_loads, dim=[start.shape[0] - 1], inputs=[start, force, torque, out_force, out_torque],
                block_dim=BLOCK, device=self.device,
            )  # fmt: skip

    def marker_loads(self, obstacle: bool = False) -> tuple:
        """(force, torque) on each particle (or obstacle) marker, (m, 3) float64 on the host."""
        arrays = (self.obstacle_force, self.obstacle_torque) if obstacle else (self.force, self.torque)
        return tuple(a.numpy() * fixed_point.RESOLUTION for a in arrays)

    def pair_list(self) -> np.ndarray:
        """(n_pairs, 2) pairs of the last step: (particle marker, particle marker or -1 - obstacle marker)."""
        return self.pairs.numpy()[: self.n_pairs]

    def diagnostics(self) -> ContactDiagnostics:
        """Read the diagnostics (one small copy each of counts and extremes) and restart the extremes."""
        counts, (gap, largest, closest) = self.counts.numpy(), self.extremes.numpy()
        self.extremes.assign(np.array([contact.BIG, 0.0, contact.BIG], dtype=np.float32))
        return ContactDiagnostics(
            pairs=self.n_pairs,
            active_pairs=int(counts[contact.ACTIVE_PAIRS]),
            wall_contacts=int(counts[contact.WALL_CONTACTS]),
            smallest_gap=math.inf if gap >= 0.5 * contact.BIG else float(gap),
            largest_force=float(largest),
            closest_distance=math.inf if closest >= 0.5 * contact.BIG else float(closest),
        )


def _surface_markers(position, normal, velocity, body, retraction, force, torque) -> contact.SurfaceMarkers:
    m = contact.SurfaceMarkers()
    m.position, m.normal, m.velocity, m.body = position, normal, velocity, body
    m.retraction, m.force, m.torque = float(retraction), force, torque
    return m
