"""Immersed-boundary marker points: body-frame templates (numpy) and their set on a device.

A template lists, per marker, its body-frame position, outward unit normal, the surface area it
stands for (the areas tile the surface exactly) and its bending segment. A cylinder's axis is
body x1 and its segments are numbered 0 … n_segments − 1 from x1 = −ℓ/2; its markers are
ordered by segment. `MarkerSet` concatenates the templates of many bodies body-major on a
device once and places them in the world frame with `warpfib.kernels.markers.place_markers`,
or, given the bent shape, with `place_deformed_markers`.
"""

import dataclasses
from dataclasses import dataclass

import numpy as np
import warp as wp

from warpfib.kernels import markers as kernels

# Markers sit this far inside the surface: with trilinear forcing the effective hydrodynamic
# surface lies about 0.3 cells outside the markers (Breugem 2012); with it a sphere's
# periodic-array drag is within 5 % (tests/test_immersed.py), without it clearly too high.
RETRACTION = 0.3

GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


@dataclass(frozen=True, eq=False)  # eq=False: identity comparison, arrays have no truth value
class MarkerTemplate:
    """Markers of one body in its body frame; the arrays are made read-only.

    positions, normals (M, 3) float32; areas (M,) float32; segment (M,) int32. volume is that
    of the solid body; length is its extent along x1 (the diameter for a sphere).
    """

    positions: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    segment: np.ndarray
    n_segments: int
    volume: float
    shape: str
    diameter: float
    length: float

    def __post_init__(self):
        m = len(self.positions)
        columns = (
            ("positions", np.float32, (m, 3)),
            ("normals", np.float32, (m, 3)),
            ("areas", np.float32, (m,)),
            ("segment", np.int32, (m,)),
        )
        for name, dtype, shape in columns:
            array = np.array(getattr(self, name), dtype=dtype)
            if array.shape != shape:
                raise ValueError(f"{name} has shape {array.shape}; {m} markers need {shape}")
            array.setflags(write=False)  # one template serves many bodies
            object.__setattr__(self, name, array)
        if m and (self.segment.min() < 0 or self.segment.max() >= self.n_segments):
            raise ValueError(f"segment: indices must lie in 0..{self.n_segments - 1} (n_segments = {self.n_segments})")

    @property
    def count(self) -> int:
        return len(self.positions)


def cylinder_template(diameter, length, spacing=0.5, n_segments=1) -> MarkerTemplate:
    """Markers on the side and the two flat end caps of a cylinder, about `spacing` apart.

    Side: n_x = n_segments · max(1, round(ℓ / (n_segments · spacing))) rings (a whole number per
    segment) at x1 = −ℓ/2 + (i + ½) h, h = ℓ / n_x, each of n_φ = max(3, round(π d / spacing))
    markers, every other ring turned by half a step; each stands for h π d / n_φ.
    Caps: n_a = max(1, round(d / (2 spacing))) annuli of width δ = d / (2 n_a); annulus a has a
    ring at its mid radius (a + ½) δ of n = max(3, round(2π (a + ½) δ / spacing)) markers, each
    standing for π (2a + 1) δ² / n. The cap at −ℓ/2 belongs to segment 0, that at +ℓ/2 to the last.
    """
    _require_positive(diameter=diameter, length=length, spacing=spacing)
    if isinstance(n_segments, bool) or not isinstance(n_segments, (int, np.integer)) or n_segments < 1:
        raise ValueError(f"n_segments = {n_segments!r} is not allowed; it must be an integer >= 1")
    radius = 0.5 * diameter

    rings_per_segment = max(1, round(length / (n_segments * spacing)))
    n_rings = n_segments * rings_per_segment
    ring_pitch = length / n_rings
    per_ring = max(3, round(np.pi * diameter / spacing))
    x = -0.5 * length + (np.arange(n_rings) + 0.5) * ring_pitch
    stagger = 0.5 * (np.arange(n_rings) % 2)
    phi = 2.0 * np.pi * (np.arange(per_ring)[None, :] + stagger[:, None]) / per_ring
    radial = np.stack([np.zeros_like(phi), np.cos(phi), np.sin(phi)], axis=-1).reshape(-1, 3)
    side_positions = radius * radial
    side_positions[:, 0] = np.repeat(x, per_ring)
    side_areas = np.full(n_rings * per_ring, ring_pitch * np.pi * diameter / per_ring)
    side_segment = np.repeat(np.arange(n_rings) // rings_per_segment, per_ring)

    cap_yz, cap_areas = _disk(radius, spacing)
    n_cap = len(cap_yz)

    def cap(side):
        return np.column_stack([np.full(n_cap, side * 0.5 * length), cap_yz]), np.tile([side, 0.0, 0.0], (n_cap, 1))

    (lo_pos, lo_nrm), (hi_pos, hi_nrm) = cap(-1.0), cap(1.0)
    return MarkerTemplate(
        positions=np.concatenate([lo_pos, side_positions, hi_pos]),
        normals=np.concatenate([lo_nrm, radial, hi_nrm]),
        areas=np.concatenate([cap_areas, side_areas, cap_areas]),
        segment=np.concatenate([np.zeros(n_cap), side_segment, np.full(n_cap, n_segments - 1)]),
        n_segments=n_segments,
        volume=float(np.pi * radius**2 * length),
        shape="cylinder",
        diameter=float(diameter),
        length=float(length),
    )


def sphere_template(diameter, spacing=0.5) -> MarkerTemplate:
    """Golden-spiral (Fibonacci) markers of equal area on a sphere, about `spacing` apart.

    M = max(4, round(π d² / spacing²)) markers (one per spacing², as on a cylinder; the spiral's
    nearest neighbours then lie about 0.95 spacing apart); marker i sits at
    x1 = R (1 − (2i + 1)/M), azimuth i · π(3 − √5), and stands for π d² / M. One segment.
    """
    _require_positive(diameter=diameter, spacing=spacing)
    count = max(4, round(np.pi * diameter**2 / spacing**2))
    axial = 1.0 - (2.0 * np.arange(count) + 1.0) / count
    ring = np.sqrt(1.0 - axial**2)
    azimuth = GOLDEN_ANGLE * np.arange(count)
    normals = np.column_stack([axial, ring * np.cos(azimuth), ring * np.sin(azimuth)])
    return MarkerTemplate(
        positions=0.5 * diameter * normals,
        normals=normals,
        areas=np.full(count, np.pi * diameter**2 / count),
        segment=np.zeros(count),
        n_segments=1,
        volume=float(np.pi * diameter**3 / 6.0),
        shape="sphere",
        diameter=float(diameter),
        length=float(diameter),
    )


class MarkerSet:
    """The markers of many bodies on one device, concatenated body-major, allocated once.

    bodies: (template, body index) pairs, one per body that has markers. On the device, once
    per distinct template (bodies given the same template object share it): template_position,
    template_normal (body frame) and template_segment, its rows; per marker: home, the body it
    was built on, and body, the body that holds it now (a break changes it: warpfib/breakage.py);
    per body slot (0 … max index, or capacity slots, those past the given bodies empty for the
    bodies a break makes): offsets (first marker), count (0 for a body without markers) and
    template_start (the first row of its template): marker m of body b reads row
    template_start[b] + m − offsets[b]. The bodies' bending segments follow each other in body
    order, segment_counts[b] (its template's n_segments, 0 without markers) a body,
    n_segment_rows in all: a marker of template segment s on body b has for good the row
    first_segment[b] + s (the segments of the bodies before b, plus s) of per-segment arrays.
    `place` writes the world-frame position, normal and velocity of every marker. out: arrays
    (position, normal, velocity) of at least n_markers to place into, e.g. shared with other
    markers that one immersed boundary forces together (their heads are used) [allocated here].
    Given a capacity (a scene whose bodies break), the templates must be sorted by segment, so
    that the markers of a segment row are one range, row_start[r] ... row_start[r + 1] - 1, and
    `follow` hands the markers of cut bodies to their new bodies.
    """

    def __init__(self, bodies, device=None, out=None, capacity=None):
        if not bodies:
            raise ValueError("bodies: give at least one (template, body index) pair")
        indices = [int(index) for _, index in bodies]
        if min(indices) < 0 or len(set(indices)) != len(indices):
            raise ValueError(f"bodies: body indices must be distinct and >= 0; got {indices}")
        self.templates = {index: template for template, index in sorted(bodies, key=lambda pair: int(pair[1]))}
        self.device = wp.get_device(device)
        self.n_bodies = max(indices) + 1 if capacity is None else int(capacity)
        if self.n_bodies <= max(indices):
            raise ValueError(
                f"capacity = {capacity} is not allowed; give more than the largest body index {max(indices)}"
            )
        counts = np.zeros(self.n_bodies, dtype=np.int32)
        counts[list(self.templates)] = [t.count for t in self.templates.values()]
        self.n_markers = int(counts.sum())
        templates = list(self.templates.values())
        self.segment_counts = np.zeros(self.n_bodies, dtype=np.int32)
        self.segment_counts[list(self.templates)] = [t.n_segments for t in templates]
        self.n_segment_rows = int(self.segment_counts.sum())

        def upload(values, dtype):
            return wp.array(np.ascontiguousarray(values), dtype=dtype, device=self.device)

        self.count = upload(counts, wp.int32)
        self.offsets = upload(np.cumsum(counts) - counts, wp.int32)
        # one copy of each distinct template, not one a body: the markers of many bodies cost a
        # body index each
        distinct = list({id(t): t for t in templates}.values())
        first_row = dict(zip(map(id, distinct), np.cumsum([0] + [t.count for t in distinct])))
        start = np.zeros(self.n_bodies, dtype=np.int32)
        start[list(self.templates)] = [first_row[id(t)] for t in templates]
        self.template_start = upload(start, wp.int32)
        self.template_position = upload(np.concatenate([t.positions for t in distinct]), wp.vec3)
        self.template_normal = upload(np.concatenate([t.normals for t in distinct]), wp.vec3)
        self.template_segment = upload(np.concatenate([t.segment for t in distinct]), wp.int32)
        self.first_segment = upload(np.cumsum(self.segment_counts) - self.segment_counts, wp.int32)
        self.home = upload(np.repeat(np.arange(self.n_bodies, dtype=np.int32), counts), wp.int32)
        self.body = wp.clone(self.home)
        if out is None:
            out = [wp.zeros(self.n_markers, dtype=wp.vec3, device=self.device) for _ in range(3)]
        self.position, self.normal, self.velocity = (array[: self.n_markers] for array in out)
        rows = self._rows = kernels.Templates()  # the arrays above, as the kernels take them
        rows.position, rows.normal, rows.segment = self.template_position, self.template_normal, self.template_segment
        rows.start, rows.offsets, rows.home, rows.body = self.template_start, self.offsets, self.home, self.body
        rows.first_segment = self.first_segment
        placed = self._placed = kernels.Placed()
        placed.position, placed.normal, placed.velocity = self.position, self.normal, self.velocity
        self.row_start = None if capacity is None else upload(self._row_start(counts), wp.int32)

    def _row_start(self, counts) -> np.ndarray:
        """Each segment row's first marker, and the end (n_markers): the templates sorted by segment."""
        offsets = np.cumsum(counts) - counts
        starts = [np.zeros(0, np.int64)]
        for index, template in self.templates.items():
            if np.any(np.diff(template.segment) < 0):
                raise ValueError(
                    f"bodies: the template of body {index} is not sorted by segment; a marker set with a "
                    "capacity needs each segment's markers in one range (forcing_template sorts them)"
                )
            starts.append(offsets[index] + np.searchsorted(template.segment, np.arange(template.n_segments)))
        return np.concatenate([*starts, [self.n_markers]])

    def follow(self, cuts, segments):
        """After a break (kernels/bodies.py `Cuts`, Segments already rewritten), the markers of the
        cut bodies' segment rows are held by the body of their row (`body`); one thread a body slot."""
        if self.row_start is None:
            raise ValueError("capacity: give the marker set a capacity for its markers to follow breaks")
        _require_rows(cuts, "cuts", ("child",), self.n_bodies, "n_bodies")
        _require_rows(segments, "segments", ("first", "count"), self.n_bodies, "n_bodies")
        _require_rows(segments, "segments", ("body",), self.n_segment_rows, "the bodies' segments")
        inputs = [cuts, segments, self.row_start, self.body]
        wp.launch(kernels.follow_rows, dim=self.n_bodies, inputs=inputs, device=self.device)

    def place(self, pose, shape=None, bodies: wp.array | None = None):
        """Markers to the world frame at the bodies' pose (kernels/bodies.py `Pose`, float32,
        world frame, at least n_bodies rows: `RigidBodies.pose`, or `warpfib.bodies.pose`).

        shape: the bent shape (kernels/fiber.py `Shape`, body frame, at least n_segment_rows
        rows of offset, quat, velocity and omega: the fibers' `shape`), a marker's row
        first_segment[body] + its template segment: each marker first moves in the body frame to p' = R_s p + t_s and
        takes that motion's velocity v_s + ω_s × p' too [None: the bodies are rigid].
        bodies: per-body int32 flags; only the markers of flagged bodies move (the others keep
        their places) [all].
        """
        _require_rows(pose, "pose", ("position", "quat", "velocity", "omega"), self.n_bodies, "n_bodies")
        selection = [int(bodies is not None), self.body if bodies is None else bodies]
        if shape is None:
            kernel, inputs = kernels.place_markers, [self._rows, *selection, pose, self._placed]
        else:
            fields = ("offset", "quat", "velocity", "omega")
            _require_rows(shape, "shape", fields, self.n_segment_rows, "the bodies' segments")
            kernel, inputs = kernels.place_deformed_markers, [self._rows, *selection, shape, pose, self._placed]
        wp.launch(kernel, dim=self.n_markers, inputs=inputs, device=self.device)


def _require_rows(struct, name: str, fields: tuple, needed: int, what: str):
    """ValueError naming the first of a struct's arrays with fewer than `needed` rows."""
    for field in fields:
        array = getattr(struct, field)
        rows = 0 if array is None else array.shape[0]
        if rows < needed:
            raise ValueError(f"{name}.{field} has {rows} entries; this marker set needs {needed} ({what})")


def _disk(radius: float, spacing: float):
    """Ring points (y, z) and their areas on a disk: see `cylinder_template` (caps)."""
    n_annuli = max(1, round(radius / spacing))
    width = radius / n_annuli
    points, areas = [], []
    for a in range(n_annuli):
        ring_radius = (a + 0.5) * width
        count = max(3, round(2.0 * np.pi * ring_radius / spacing))
        angle = 2.0 * np.pi * np.arange(count) / count
        points.append(ring_radius * np.column_stack([np.cos(angle), np.sin(angle)]))
        areas.append(np.full(count, np.pi * (2 * a + 1) * width**2 / count))
    return np.concatenate(points), np.concatenate(areas)


def _require_positive(**values):
    for name, value in values.items():
        number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
        if not number or not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name} = {value!r} is not allowed; it must be a finite number > 0")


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
