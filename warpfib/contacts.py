"""Marker contacts between bodies, walls and an obstacle: host side of `warpfib.kernels.contact`.

Forces follow Derksen (2020) Table 2; the kernel module's docstring defines delta, delta_x, the
relative velocities and the deep-overlap backstop. The host launches a fixed sequence of
kernels and reads nothing back: every decision is taken on the device, by flags that the
kernels read and return on, with launch sizes fixed at their bounds, so a step can be
captured as a CUDA graph. `compute()` once a step, after the markers are placed:

  1. how far any true-surface point may have moved since the last search by the end of this
     step (rigid bodies: a bound from the pose, one thread a body; deforming bodies: each
     point), and from it whether to search: when two bodies, or a body and the obstacle
     (obstacle_speed), may have closed in by more than the skin. Pairs found within the force
     reach + skin at a search then hold every pair within the force reach until the next one
     (a Verlet list), whatever the speeds, and a step where nothing moved far searches nothing.
  2. a search: bounding capsules within reach + skin of each other or of a wall give each body
     its neighbours (the obstacle has several: its gap is to the nearest); the points within reach of a neighbour's capsule or a wall (only they can
     be in a pair) go into a cell grid (cells of at least the reach, a linked list a cell);
     each finds its partners there and writes them to its run of the partner list.
  3. forces, one block a chunk (at most CHUNK points of a marker range): each listed point sums
     Table 2 over its partners and walls and the backstop against its neighbour bodies, and
     writes its load; the block writes the chunk's sum, a small kernel each range's sum of its
     chunks in order. `forces()` repeats this for the contact sub-steps.

Pair list capacity: sized up front (ENTRIES_PER_POINT a point); a point whose run does not fit
is marked and finds its partners in the grid at every evaluation instead (the same pairs, more
slowly), so no pair is ever dropped. The host sees the entries needed when it next reads
(`diagnostics()`, at outputs), grows the list to 1.5 times that and searches again at the next
step; growth stops at `max_capacity`, where `ContactOverflowError` says so.

Outputs (world frame, zero where nothing touches): per particle marker force and torque (about
its body's centre; a pair's force acts at its midpoint), per obstacle marker force and torque
(about `Obstacle.centre`), both in fixed point (`marker_loads()` reads them; kept only with
record_loads, as nothing of a step reads them), their sums over
the marker ranges (`segment_force`, `segment_torque`, which also hold the backstop's reactions
on the bodies) and over the obstacle, added up in fixed point.

Bodies that break (`segments`, kernels/bodies.py `Segments`: a body is a range of segment rows
that a break splits): a marker's body is the marker set's `body` of it now, a chunk's that of
its first marker, a backstop reaction goes to the range of the segment row it hits, and after
each break `follow(cuts)` gives the slots concerned the capsule and backstop shape of their
new ranges and makes the next evaluation search. A slot no body holds has no capsule: it is
never near anything.

On one slab of a decomposed lattice (`block`, `comm`: warpfib.parallel) every process has every
point; each computes the points whose heights its slab owns at the search (with the points
within reach of its heights as their partners), and the range sums and diagnostics are added
over all slabs, which gives the single-process loads bit for bit. `marker_loads`, `n_pairs`
and `pair_list` are then the slab's own points'.
"""

import itertools
import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from warpfib.block import Block
from warpfib.kernels import contact, contact_bodies, contact_points, contact_search, fixed_point
from warpfib.kernels.bodies import Cuts, Pose
from warpfib.kernels.lattice import FACES
from warpfib.markers import MarkerSet
from warpfib import units
from warpfib.scene import ContactSettings
from warpfib.scene.checks import MACH_LIMIT
from warpfib.scene.model import TIP_SPEED

BLOCK = 128  # threads a block of the chunk and point-motion kernels (1 on CPU)
CHUNK = 1024  # points a chunk: the work of one block of the select, force and point-motion kernels
ENTRIES_PER_POINT = 8  # initial partner list entries a point (a pair takes one on each side)
PAIRS_PER_MARKER = 32  # default max_capacity, entries a point: a marker faces ~16 within reach on one surface
GROWTH = 1.5  # a list that overflowed grows to this times the entries needed


class ContactOverflowError(RuntimeError):
    """More marker pairs than the pair list may hold."""


def skin_for(speed: float, obstacle_speed: float = 0.0) -> float:
    """The skin (cells) for bodies moving at up to `speed` cells a step and an obstacle at up to
    `obstacle_speed`: twice the fastest closing speed, so that at those speeds a search comes
    every second step at most."""
    return 2.0 * (speed + max(speed, obstacle_speed))


def contact_speed(scene) -> float:
    """The fastest a body's marker may move, cells a step, for the contact skin: the scene's own
    estimate of its particles' and liquid's speeds (Scene.speeds, an impeller's blade tip left to
    `contact_skin`) or the speed of the lattice's Mach limit, whichever is larger (a body that
    outruns the latter breaks the lattice first)."""
    speeds = [v for k, v in scene.speeds().items() if k != TIP_SPEED]
    return max([units.SOUND_SPEED * MACH_LIMIT, *speeds])


def contact_skin(scene) -> float:
    """Cells the contact search of `scene` reaches past the force reach (`skin_for`):
    its bodies at `contact_speed`, its impeller (the contacts' obstacle) at the blade-tip speed."""
    tip = 0.0 if scene.impeller is None else scene.impeller.tip_speed
    return skin_for(contact_speed(scene), tip)


@dataclass(frozen=True, eq=False)  # arrays inside: compare by identity
class Obstacle:
    """Markers of a body that contacts never move (the impeller); the reaction on it is recorded.

    position, normal, velocity: (M,) wp.vec3 world-frame device arrays that their owner updates
    in place before each `Contacts.compute`. centre: the point obstacle torques are about.
    capsules: bounding capsules whose union encloses the obstacle's true surface whenever the
    contacts search: a (K,) `contact_points.Capsule` world-frame device array that the owner
    updates in place with the markers (`capsule_array` makes one), or a sequence of
    ((ax, ay, az), (bx, by, bz), radius), axis segments and radii that never move. The search
    measures a body's gap to the obstacle to the nearest of them. retraction: as for the
    particle markers.
    """

    position: wp.array
    normal: wp.array
    velocity: wp.array
    centre: tuple
    capsules: object
    retraction: float

    @property
    def count(self) -> int:
        return self.position.shape[0]


def capsule_array(capsules, device) -> wp.array:
    """(K,) `contact_points.Capsule` device array of ((ax, ay, az), (bx, by, bz), radius) capsules."""
    out = []
    for a, b, radius in capsules:
        if not (math.isfinite(radius) and radius >= 0.0):
            raise ValueError(f"capsule radius = {radius} is not allowed; give cells >= 0")
        c = contact_points.Capsule()
        c.a, c.b, c.radius = wp.vec3(*a), wp.vec3(*b), float(radius)
        out.append(c)
    return wp.array(out, dtype=contact_points.Capsule, device=device)


@dataclass(frozen=True)
class ContactDiagnostics:
    """pairs: marker pairs within the search reach at the last search; active_pairs,
    wall_contacts, backstops: those with a non-zero force at the last evaluation (backstops:
    points pushed out of a body or back from beyond a wall); smallest_gap: the smallest normal
    distance delta of a contact with a force (< 0: overlap; a backstop's is minus its depth;
    inf if none) and largest_force: the largest |F| of one contact, both since the previous
    read; closest_distance: the smallest distance between the two true-surface points of a
    contact with a force (to a wall: its distance), since the previous read (delta can be
    negative for points that are not close, e.g. rim markers).
    """

    pairs: int
    active_pairs: int
    wall_contacts: int
    backstops: int
    smallest_gap: float
    largest_force: float
    closest_distance: float


def template_capsule(template, retraction: float) -> tuple:
    """(half length, radius) of a capsule along body x, centred on the body origin, enclosing the
    template's true-surface points p + r n: the smallest radius, then the shortest segment."""
    p = _true_surface(template, retraction)
    rho2 = p[:, 1] ** 2 + p[:, 2] ** 2
    radius = math.sqrt(rho2.max())
    half = np.abs(p[:, 0]) - np.sqrt(np.maximum(radius**2 - rho2, 0.0))
    return max(0.0, float(half.max())), radius


def _true_surface(template, retraction: float) -> np.ndarray:
    return template.positions.astype(np.float64) + retraction * template.normals


class Contacts:
    """Contact forces on the markers of a `MarkerSet` (body-major), allocated once.

    size: (nx, ny, nz) cells; periodic: three bools, walls are the planes of the other faces.
    retraction: how far the markers sit inside the true surface (markers.RETRACTION).
    settings: Table 2 coefficients (scene [contacts]); whether to build contacts at all is the
    caller's choice (settings.enabled is not read here). obstacle: optional `Obstacle`, body
    index n_bodies. capsule_margin: extra capsule radius per body (scalar or (n_bodies,)) for
    markers that bending moves off the rigid template; `set_capsule_margin` updates it.
    segment_start: (n_ranges + 1,) marker ranges, each within one body, for
    `segment_force`/`segment_torque` [one range per body]. capacity: initial partner list
    entries [ENTRIES_PER_POINT a point]; max_capacity: the most it may grow to
    [PAIRS_PER_MARKER a point]. speed, obstacle_speed: the fastest a body's marker and an
    obstacle marker may move, cells a step (e.g. the impeller tip speed); skin: cells added to
    the search reach [skin_for(speed, obstacle_speed)]. deforming: whether markers move
    relative to their body (bending), which the search schedule then tracks point by point.
    block, comm: the lattice block whose heights these contacts own and its links to the
    other slabs (Fluid.block, Fluid.comm) [the whole grid, in one process]. record_loads:
    whether to keep each marker's load for `marker_loads()` (48 B a marker) [yes].
    segments: the bodies' segment ranges (kernels/bodies.py `Segments`, one slot a body of the
    marker set), which a break rewrites; with them segment_start must give one range a segment
    row, and `follow` keeps the contacts on the bodies a break makes [the bodies as built].
    """

    def __init__(
        self,
        markers: MarkerSet,
        size,
        periodic,
        retraction: float,
        settings: ContactSettings | None = None,
        obstacle: Obstacle | None = None,
        capsule_margin=0.0,
        segment_start=None,
        capacity: int | None = None,
        max_capacity: int | None = None,
        skin: float | None = None,
        speed: float = 0.0,
        obstacle_speed: float = 0.0,
        deforming: bool = False,
        block: Block | None = None,
        comm=None,
        record_loads: bool = True,
        segments=None,
    ):
        for name, value in (("speed", speed), ("obstacle_speed", obstacle_speed)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} = {value} is not allowed; give cells a step >= 0")
        skin = skin_for(speed, obstacle_speed) if skin is None else skin
        if not (math.isfinite(skin) and skin >= 0.0):
            raise ValueError(f"skin = {skin} is not allowed; give cells >= 0")
        settings = settings or ContactSettings()
        force_reach = math.hypot(settings.delta_d, settings.lam)  # no pair has a force beyond it
        self.skin = skin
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
        self.n_points = self.n_markers + (0 if obstacle is None else obstacle.count)
        self.deforming = bool(deforming)
        self._segments = segments
        if segments is not None:
            slots, rows = segments.count.shape[0], segments.body.shape[0]
            if slots != self.n_bodies or rows != markers.n_segment_rows:
                raise ValueError(
                    f"segments has {slots} slots and {rows} segment rows; the marker set has "
                    f"{self.n_bodies} slots and {markers.n_segment_rows} segment rows"
                )

        self.law = contact.ContactLaw()
        for name in ("k", "delta0", "lam", "kn", "delta_d", "delta_sat", "kt"):
            setattr(self.law, name, float(getattr(settings, name)))
        self.law.reach = force_reach
        self.domain = contact_points.ContactDomain()
        self.domain.size = wp.vec3(*size)
        self.domain.periodic = wp.vec3i(*(int(p) for p in periodic))
        self.domain.reach = self.reach
        whole = Block.whole([max(1, math.ceil(n)) for n in size], periodic)
        self.domain.block = (block or whole).grid()
        self.comm = comm
        self._still_walls = wp.zeros(len(FACES), dtype=wp.vec3, device=d)
        # what a search lists; its parts are filled in place (a struct holds copies of those set in it)
        self.pairs = contact_points.Pairs()

        self._build_bodies(retraction, capsule_margin, segments)
        self._build_points(retraction, bool(record_loads))
        self._build_ranges(segment_start)
        self._build_schedule(obstacle_speed)
        self._build_grid(size)
        self.capacity = int(capacity or max(1024, ENTRIES_PER_POINT * self.n_points))
        self.max_capacity = int(max_capacity or max(self.capacity, PAIRS_PER_MARKER * self.n_points))
        if self.capacity > self.max_capacity:
            raise ValueError(f"capacity = {self.capacity} is more than max_capacity = {self.max_capacity}")
        self.partners = self.pairs.partners
        self.partners.start = wp.zeros(self.n_points, dtype=wp.int32, device=d)
        self.partners.count = wp.zeros(self.n_points, dtype=wp.int32, device=d)
        self.partners.ids = wp.zeros(self.capacity, dtype=wp.int32, device=d)

    # --- set-up -------------------------------------------------------------------------------

    def _build_bodies(self, retraction, capsule_margin, segments):
        """Per body slot: capsule, extent and backstop shape from its template (kept as built for
        `follow`), its segments; neighbour lists."""
        d, n = self.device, self.n_bodies
        capsules = np.zeros((n, 2))
        capsules[:, 1] = -contact_points.BIG  # a body without markers never comes near anything
        extent = np.zeros(n)
        kind, radius, half, counts = np.zeros(n, np.int32), np.zeros(n), np.zeros(n), np.ones(n, np.int32)
        for index, template in self.markers.templates.items():
            capsules[index] = template_capsule(template, retraction)
            extent[index] = np.linalg.norm(_true_surface(template, retraction), axis=1).max()
            kind[index] = {"cylinder": contact.CYLINDER, "sphere": contact.SPHERE}.get(template.shape, contact.NO_SHAPE)
            radius[index], half[index] = 0.5 * template.diameter, 0.5 * template.length
            counts[index] = template.n_segments

        def upload(values, dtype=float):
            return wp.array(np.asarray(values, np.int32 if dtype is wp.int32 else np.float32), dtype=dtype, device=d)

        built = self._built = contact_bodies.Outlines()
        built.capsule_half_length, built.template_radius = upload(capsules[:, 0]), upload(capsules[:, 1])
        built.extent, built.kind = upload(extent), upload(kind, wp.int32)
        built.radius, built.half_length = upload(radius), upload(half)
        self.half_length = wp.clone(built.capsule_half_length)
        self.extent = wp.clone(built.extent)
        self.shapes = contact.Shapes()
        self.shapes.kind, self.shapes.radius = wp.clone(built.kind), wp.clone(built.radius)
        self.shapes.half_length, self.shapes.template_radius = (
            wp.clone(built.half_length),
            wp.clone(built.template_radius),
        )
        self.radius = self.shapes.capsule_radius = wp.zeros(n, dtype=float, device=d)
        self.margin = wp.zeros(n, dtype=float, device=d)
        self.set_capsule_margin(capsule_margin)
        self._capsules = contact_points.Capsules()  # the bodies' poses are set at each search
        self._capsules.half_length, self._capsules.radius = self.half_length, self.radius
        self.shapes.fiber = upload(np.arange(n), wp.int32)  # a break's follow sets its fragments' fibers
        if segments is None:
            self.shapes.segments, self.shapes.first = upload(counts, wp.int32), self.markers.first_segment
        else:
            self.shapes.segments, self.shapes.first = segments.count, segments.first  # a break rewrites them
        self.neighbours = self.pairs.neighbours
        self.neighbours.ids = wp.zeros(
            n * contact_points.MAX_NEIGHBOURS + n, dtype=wp.int32, device=d
        )  # the obstacle's: n
        self.neighbours.count = wp.zeros(n + 1, dtype=wp.int32, device=d)
        self.neighbours.near_wall = wp.zeros(n, dtype=wp.int32, device=d)
        # per body: anything within reach at the last search
        self.near = self.pairs.near = wp.zeros(n, dtype=wp.int32, device=d)

    def _build_points(self, retraction, record_loads):
        """Particle and obstacle markers as one point set, their loads (empty unless recorded)
        and per-point flags."""
        d, o = self.device, self.obstacle
        self.record_loads = record_loads
        n = self.n_markers if record_loads else 0
        m = 0 if o is None or not record_loads else o.count
        self.force = wp.zeros((n, 3), dtype=wp.int64, device=d)  # fixed point: marker_loads()
        self.torque = wp.zeros((n, 3), dtype=wp.int64, device=d)
        self.obstacle_force = wp.zeros((m, 3), dtype=wp.int64, device=d)
        self.obstacle_torque = wp.zeros((m, 3), dtype=wp.int64, device=d)
        pts = contact_points.Points()
        mk = self.markers
        pts.particles = _surface_markers(
            mk.position, mk.normal, mk.velocity, mk.body, mk.home, retraction, self.force, self.torque
        )
        if o is None:
            empty = wp.zeros(0, dtype=wp.vec3, device=d)
            none = wp.zeros(0, dtype=wp.int32, device=d)
            pts.obstacle = _surface_markers(
                empty,
                empty,
                empty,
                none,
                none,
                0.0,
                self.obstacle_force,
                self.obstacle_torque,
            )
            capsules = wp.zeros(0, dtype=contact_points.Capsule, device=d)
        else:
            capsules = o.capsules if isinstance(o.capsules, wp.array) else capsule_array(o.capsules, d)
            if capsules.dtype is not contact_points.Capsule or capsules.ndim != 1 or capsules.shape[0] == 0:
                raise ValueError("obstacle capsules: give one or more, as a Capsule device array or (a, b, radius)")
            body = wp.full(m, self.n_bodies, dtype=wp.int32, device=d)
            pts.obstacle = _surface_markers(
                o.position, o.normal, o.velocity, body, body, o.retraction, self.obstacle_force, self.obstacle_torque
            )
            pts.obstacle_centre = wp.vec3(*o.centre)
        pts.n_particles, pts.n_bodies = self.n_markers, self.n_bodies
        self.points = pts
        self._capsules.obstacle = capsules
        self.active = self.pairs.active = wp.zeros(self.n_points, dtype=wp.int32, device=d)  # listed at the last search

    def _build_ranges(self, segment_start):
        """The ranges loads are summed over (segment_start, then the obstacle), their chunks, the
        sums of a force evaluation, and the range that takes the backstop's reactions on each
        body segment."""
        d, mk = self.device, self.markers
        offsets, body, first_row = mk.offsets.numpy(), mk.body.numpy(), mk.first_segment.numpy()
        start = np.append(offsets, self.n_markers) if segment_start is None else np.asarray(segment_start, np.int64)
        if start[0] != 0 or start[-1] != self.n_markers or np.any(np.diff(start) < 0):
            raise ValueError(f"segment_start must rise from 0 to {self.n_markers} markers")
        filled = np.diff(start) > 0
        if np.any(body[start[:-1][filled]] != body[start[1:][filled] - 1]):
            raise ValueError("segment_start: each range must lie within one body")
        self.n_ranges = len(start) - 1
        if self._segments is not None:  # a break splits a body between two segment rows
            row = np.concatenate([first_row[i] + t.segment for i, t in mk.templates.items()])  # of each marker
            ranges = np.arange(self.n_ranges)
            one_a_row = self.n_ranges == mk.n_segment_rows and np.all(
                (row[start[:-1][filled]] == ranges[filled]) & (row[start[1:][filled] - 1] == ranges[filled])
            )
            if not one_a_row:
                raise ValueError(
                    f"segment_start has {self.n_ranges} ranges; with segments give one range a segment row "
                    f"({mk.n_segment_rows}), the markers of that row"
                )
        self.segment_start = wp.array(start.astype(np.int32), dtype=wp.int32, device=d)
        bounds = np.append(start, self.n_points) if self.obstacle is not None else start
        pieces = [np.arange(a, b, CHUNK) for a, b in itertools.pairwise(bounds)]
        chunks = contact_points.Chunks()
        chunk_start = np.concatenate([*pieces, [self.n_points]])
        self.n_chunks = n_chunks = len(chunk_start) - 1
        chunks.start = wp.array(chunk_start.astype(np.int32), dtype=wp.int32, device=d)
        chunks.active = wp.zeros(n_chunks, dtype=wp.int32, device=d)
        self.chunks = chunks
        sums = self._sums = contact.ForceSums()
        sums.chunk_force = wp.zeros((n_chunks, 3), dtype=wp.int64, device=d)  # fixed point
        sums.chunk_torque = wp.zeros((n_chunks, 3), dtype=wp.int64, device=d)
        n_sums = len(bounds) - 1
        self._first_chunk = wp.array(
            np.cumsum([0] + [len(p) for p in pieces]).astype(np.int32), dtype=wp.int32, device=d
        )
        self._range_sums = wp.zeros((2, n_sums, fixed_point.COUNTED), dtype=wp.int64, device=d)  # force, torque
        self._range_force = wp.zeros(n_sums, dtype=wp.vec3, device=d)
        self._range_torque = wp.zeros(n_sums, dtype=wp.vec3, device=d)
        self.segment_force, self.segment_torque = (
            self._range_force[: self.n_ranges],
            self._range_torque[: self.n_ranges],
        )
        if self.obstacle is None:
            self.obstacle_total_force = wp.zeros(1, dtype=wp.vec3, device=d)
            self.obstacle_total_torque = wp.zeros(1, dtype=wp.vec3, device=d)
        else:
            self.obstacle_total_force, self.obstacle_total_torque = self._range_force[-1:], self._range_torque[-1:]
        sums.reaction_force = wp.zeros((n_sums, 3), dtype=wp.int64, device=d)
        sums.reaction_torque = wp.zeros((n_sums, 3), dtype=wp.int64, device=d)
        self.counts = sums.counts = wp.zeros(contact.COUNTERS, dtype=wp.int32, device=d)
        self.extremes = sums.extremes = wp.array([contact_points.BIG, 0.0, contact_points.BIG], dtype=float, device=d)
        reaction = np.zeros(mk.n_segment_rows, np.int32)  # the range of each segment row's first marker
        for index, template in mk.templates.items():
            for s in range(template.n_segments):
                first = offsets[index] + (int(np.argmax(template.segment == s)) if np.any(template.segment == s) else 0)
                reaction[first_row[index] + s] = np.searchsorted(start, first, side="right") - 1
        self.shapes.reaction_range = wp.array(reaction, dtype=wp.int32, device=d)

    def _build_schedule(self, obstacle_speed):
        d = self.device
        s = contact_search.Search()
        s.flag = wp.zeros(1, dtype=wp.int32, device=d)
        s.steps = wp.full(1, -1, dtype=wp.int32, device=d)
        s.motion = wp.zeros(1, dtype=float, device=d)
        s.listed = wp.zeros(2, dtype=wp.int32, device=d)
        s.entries = wp.zeros(2, dtype=wp.int32, device=d)
        s.skin = float(self.skin)
        s.obstacle_speed = float(obstacle_speed)
        self.search = s
        self._anchor_pos = wp.zeros(self.n_bodies, dtype=wp.vec3, device=d)
        self._anchor_quat = wp.zeros(self.n_bodies, dtype=wp.quat, device=d)
        self._anchor_points = wp.zeros(self.n_markers if self.deforming else 0, dtype=wp.vec3, device=d)

    def _build_grid(self, size):
        """Cells of at least the reach that tile the domain (an axis of n cells wraps exactly)."""
        d = self.device
        dims = np.maximum(1, np.floor(size / self.reach)).astype(np.int64)
        while np.prod(dims) > 2**27:  # a huge box: wider cells, the same pairs
            dims = np.maximum(1, dims // 2)
        g = self.grid = self.pairs.grid
        g.dims = wp.vec3i(*(int(n) for n in dims))
        g.width = wp.vec3(*(size / dims))
        g.head = wp.full(int(np.prod(dims)), -1, dtype=wp.int32, device=d)
        g.next = wp.zeros(self.n_points, dtype=wp.int32, device=d)
        g.points = wp.zeros(self.n_points, dtype=wp.vec3, device=d)
        g.ids = wp.zeros(self.n_points, dtype=wp.int32, device=d)

    def set_capsule_margin(self, margin):
        """Extra capsule radius (cells, scalar or (n_bodies,)) enclosing the bodies' deformed
        markers, over each held slot's template capsule (an empty slot stays without one)."""
        margin = np.broadcast_to(np.asarray(margin, dtype=np.float64), (self.n_bodies,))
        if np.any(margin < 0.0) or not np.all(np.isfinite(margin)):
            raise ValueError("capsule_margin: give finite numbers of cells >= 0")
        self.margin.assign(margin.astype(np.float32))
        wp.launch(
            contact_bodies.widen_capsules,
            self.n_bodies,
            [self.shapes.template_radius, self.margin, self.radius],
            device=self.device,
        )

    def follow(self, cuts: Cuts):
        """After a break rewrote the segment ranges (kernels/bodies.py `Cuts`: per slot the
        child cut off it, or every held slot): the slots' capsules, extents and backstop shapes
        from their ranges (kernels/contact_bodies.py), and a search at the next evaluation.
        One launch, nothing read back."""
        if self._segments is None:
            raise ValueError("follow: these contacts were built without segments; give Contacts(segments=...)")
        wp.launch(
            contact_bodies.follow_bodies,
            self.n_bodies,
            [
                cuts,
                self._segments,
                self._built,
                self.margin,
                self.shapes,
                self.half_length,
                self.extent,
                self.search,
            ],
            device=self.device,
        )

    # --- a step -------------------------------------------------------------------------------

    def compute(self, pose: Pose, wall_velocity: wp.array | None = None, search: bool | None = None):
        """Contact loads of this step from the placed markers, searching first if the device
        finds it needed (search=True: search anyway; False: the forces of the last search's
        pairs, as `forces`).

        pose: the bodies' (kernels/bodies.py `Pose`, world frame: `RigidBodies.pose`, or
        `warpfib.bodies.pose`), as given to `MarkerSet.place`. wall_velocity: (6,) vec3 per face
        in FACES order (Fluid.wall_velocity) [walls at rest].
        """
        if search is not False:
            self._track_motion(pose)
            self._search(pose, bool(search))
        self.forces(pose, wall_velocity)

    def _track_motion(self, pose: Pose):
        d = self.device
        if self.deforming:
            wp.launch_tiled(
                contact_search.point_motion,
                dim=[-(-self.n_markers // CHUNK)],
                inputs=[CHUNK, self.points.particles, self._anchor_points, self.search],
                block_dim=BLOCK,
                device=d,
            )
        else:
            wp.launch(
                contact_search.body_motion,
                self.n_bodies,
                [pose, self._anchor_pos, self._anchor_quat, self.extent, self.radius, self.search],
                device=d,
            )

    def _search(self, pose: Pose, forced: bool):
        """The search kernels (each returns at once unless begin_search flagged a search)."""
        d, s, g = self.device, self.search, self.grid
        wp.launch(contact_search.begin_search, 1, [int(forced), s, self.neighbours], device=d)
        wp.launch(contact_search.clear_cells, self.n_points, [s, g], device=d)
        n_capsules = self.n_bodies + (self.obstacle is not None)
        caps = self._capsules
        caps.position, caps.quat = pose.position, pose.quat
        wp.launch(
            contact_search.find_neighbours,
            (n_capsules, n_capsules),
            [caps, n_capsules, self.domain, s, self.neighbours, self._anchor_pos, self._anchor_quat],
            device=d,
        )
        wp.launch_tiled(
            contact_search.select_points,
            dim=[self.n_chunks],
            inputs=[
                self.points,
                self.chunks,
                self.pairs,
                caps,
                self.domain,
                s,
                int(self.deforming),
                self._anchor_points,
            ],
            block_dim=BLOCK,
            device=d,
        )
        wp.launch(contact_search.insert_points, self.n_points, [s, g], device=d)
        wp.launch(contact_search.find_partners, self.n_points, [self.points, s, self.domain, self.pairs], device=d)

    def forces(self, pose: Pose, wall_velocity: wp.array | None = None):
        """Table 2 forces and the backstop on the points listed at the last search, at the
        markers' present places (the contact sub-steps), and their range sums; pose, wall_velocity
        as for `compute`."""
        d = self.device
        self.domain.wall_velocity = self._still_walls if wall_velocity is None else wall_velocity
        self.counts.zero_()  # the active-contact counters count this evaluation only
        wp.launch_tiled(
            contact.contact_loads,
            dim=[self.n_chunks],
            inputs=[self.points, self.chunks, self.pairs, self.shapes, pose, self.law, self.domain, self._sums],
            block_dim=BLOCK,
            device=d,
        )
        sums = (self._range_sums[0], self._range_sums[1])
        wp.launch(contact.sum_ranges, self._range_force.shape[0], [self._first_chunk, self._sums, *sums], device=d)
        if self.comm is not None:
            self.comm.sum(self._range_sums)
        wp.launch(
            fixed_point.read_loads, self._range_force.shape[0], [*sums, self._range_force, self._range_torque], device=d
        )

    # --- host reads (outputs, tests) ----------------------------------------------------------

    def marker_loads(self, obstacle: bool = False) -> tuple:
        """(force, torque) on each particle (or obstacle) marker, (m, 3) float64 on the host.
        The backstop's reactions act on the bodies as a whole: they are in the range sums only."""
        if not self.record_loads:
            raise RuntimeError("marker_loads: these contacts keep no per-marker loads (record_loads is off)")
        arrays = (self.obstacle_force, self.obstacle_torque) if obstacle else (self.force, self.torque)
        return tuple(a.numpy() * fixed_point.RESOLUTION for a in arrays)

    @property
    def n_pairs(self) -> int:
        """Marker pairs within the search reach at the last search (a host read)."""
        return int(self.search.entries.numpy()[0]) // 2

    def near_anything(self) -> bool:
        """Whether some capsule was within reach of another or of a wall at the last search (a host read)."""
        return bool(self.near.numpy().any() or self.neighbours.count.numpy()[self.n_bodies])

    def pair_list(self) -> np.ndarray:
        """(n_pairs, 2) pairs of the last search: (particle marker, particle marker or -1 - obstacle
        marker), each once."""
        start, count = self.partners.start.numpy(), self.partners.count.numpy()
        listed = np.flatnonzero(self.active.numpy()[: self.n_markers])
        if np.any(start[listed] < 0):
            raise ContactOverflowError(
                "the last search's pairs did not fit the list; read diagnostics() and search again"
            )
        runs = [np.arange(a, a + c) for a, c in zip(start[listed], count[listed])]
        other = self.partners.ids.numpy()[np.concatenate(runs)] if runs else np.zeros(0, np.int32)
        own = np.repeat(listed, count[listed])
        obstacle = other >= self.n_markers
        keep = obstacle | (own < other)
        other = np.where(obstacle, -1 - (other - self.n_markers), other)
        return np.column_stack([own[keep], other[keep]])

    def diagnostics(self) -> ContactDiagnostics:
        """Read the diagnostics (one small copy each of counts, extremes and entries), restart
        the extremes, and grow the partner list if a search since the last read overflowed it."""
        counts, extremes = self.counts.numpy().copy(), self.extremes.numpy().copy()  # (views on the CPU)
        listed, needed = (int(n) for n in self.search.entries.numpy())
        self.extremes.assign(np.array([contact_points.BIG, 0.0, contact_points.BIG], dtype=np.float32))
        self.search.entries.assign(np.array([listed, 0], dtype=np.int32))
        self._grow(needed)
        gap, largest, closest = (float(v) for v in extremes)
        if self.comm is not None:  # over all slabs
            counts, listed = self.comm.gather(counts[None]).sum(axis=0), int(self.comm.total(listed))
            gap, closest = self.comm.extreme([gap, closest], largest=False)
            (largest,) = self.comm.extreme([largest], largest=True)
        return ContactDiagnostics(
            pairs=listed // 2,
            active_pairs=int(counts[contact.PAIR_ENTRIES]) // 2,
            wall_contacts=int(counts[contact.WALL_CONTACTS]),
            backstops=int(counts[contact.BACKSTOPS]),
            smallest_gap=math.inf if gap >= 0.5 * contact_points.BIG else float(gap),
            largest_force=float(largest),
            closest_distance=math.inf if closest >= 0.5 * contact_points.BIG else float(closest),
        )

    def _grow(self, needed: int):
        """A list too short for `needed` entries grows (GROWTH x needed), and the next step searches."""
        if needed <= self.capacity:
            return
        if needed > self.max_capacity:
            raise ContactOverflowError(
                f"{needed} partner entries lie within {self.reach:.3g} cells of each other, more than "
                f"max_capacity = {self.max_capacity}: bodies overlap deeply (check the time step and contact "
                "stiffness) or raise max_capacity"
            )
        self.capacity = min(self.max_capacity, math.ceil(GROWTH * needed))
        grown = wp.zeros(self.capacity, dtype=wp.int32, device=self.device)
        wp.copy(grown, self.partners.ids)  # the last search's runs stay valid until the next one
        self.partners.ids = grown
        self.search.steps.fill_(-1)  # the device's schedule: search at the next evaluation


def _surface_markers(
    position, normal, velocity, body, fiber, retraction, force, torque
) -> contact_points.SurfaceMarkers:
    m = contact_points.SurfaceMarkers()
    m.position, m.normal, m.velocity, m.body, m.fiber = position, normal, velocity, body, fiber
    m.retraction, m.force, m.torque = float(retraction), force, torque
    return m
