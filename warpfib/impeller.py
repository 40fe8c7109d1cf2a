"""The impeller: a pitched-blade turbine of surface markers turning at a prescribed speed
(Derksen 2020, §4), its share of the immersed boundary, and the torque it takes.

Geometry (impeller frame: origin at the hub centre, z up; settings in warpfib.scene.impeller):
each blade is a flat box, radially from inside the hub to D/2, W wide along its chord
c = cos α t + sin α z and b thick along n = sin α t − cos α z (t the tangent in the direction of
rotation), so its front face n pushes the liquid down; the hub is a vertical cylinder, the
shaft a vertical cylinder from the hub centre up to the lid. Every part carries markers about
`spacing` apart on all its faces, with outward normals and the areas they stand for; the markers
of a part that lie inside another part are dropped, so the markers cover the surface of the
union. The angle is integrated exactly from the ramp, θ(t) = 2πN t²/(2 t_r) for t ≤ t_r and
2πN (t − t_r/2) after, in float64: on the device from its step count when the markers are placed
(kernels/impeller.py), on the host for the outputs (`turned`), in the same operations.

Torque: the z torque about the axis of the fluid (the immersed boundary's loads on the impeller's
markers: minus what they handed the liquid, kernels/ibm.py) and of the contacts (the reactions
of the particles on its markers, each contact sub-step weighted by its share of the step) is
recorded on the device at every step, in the row a device cursor picks, and read only at
outputs. The drive torque Γ that keeps the prescribed speed is minus that load; the power
number is Po = 2π N Γ / (ρ N³ D⁵), N the steady speed.
"""

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from warpfib import units
from warpfib.contacts import Obstacle, capsule_array
from warpfib.kernels import impeller as kernels
from warpfib.kernels.markers import Placed
from warpfib.markers import cylinder_template
from warpfib.scene import SceneError

LOAD_RANGE = 2048  # impeller markers per immersed-boundary load range (one block reduces each)
CULL = 1e-6  # cells: a marker deeper than this inside another part is dropped
CAPSULE_MARGIN = 0.01  # cells added to the bounding capsules' radii against float32 rounding
BLADE_PIECE = 2.0  # a blade's bounding capsules: chord pieces at most this many thicknesses wide
MESH_SIDES = 32  # polygon sides of the hub and shaft in the playback mesh
OVERLAP_SAMPLING = 0.25  # cells between the points of a particle's axis checked against the impeller


def turned(n, ramp, step) -> float:
    """Angle (radians, float64, not wrapped) after `step` steps of an impeller turning `n`
    revolutions per step once ramped up over `ramp` steps."""
    t = float(step)
    if t >= ramp:
        return 2.0 * math.pi * n * (t - 0.5 * ramp)
    return 2.0 * math.pi * n * t * t / (2.0 * ramp)


def angular_speed(n, ramp, step) -> float:
    """ω = 2πN min(t / t_r, 1), radians per step, of N = `n` revolutions per step ramped up over
    t_r = `ramp` steps."""
    return 2.0 * math.pi * n * (1.0 if step >= ramp else step / ramp)


@dataclass(frozen=True)
class _Part:
    """Markers on one solid's surface (impeller frame), its signed distance function and
    capsules (a, b, radius) whose union encloses it."""

    positions: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    distance: object  # (m, 3) points -> (m,) signed distance, < 0 inside
    capsules: list


@dataclass(frozen=True)
class ImpellerMarkers:
    """Markers on the impeller's surface in its frame, not retracted: positions, normals (m, 3), areas (m,)."""

    positions: np.ndarray
    normals: np.ndarray
    areas: np.ndarray

    @property
    def count(self) -> int:
        return len(self.areas)


def _grid(length: float, spacing: float) -> np.ndarray:
    """Cell-centred offsets across a face of this length, about `spacing` apart, about its middle."""
    n = max(1, round(length / spacing))
    return ((np.arange(n) + 0.5) / n - 0.5) * length


def _rectangle(middle, e1, l1, e2, l2, normal, spacing):
    a, b = _grid(l1, spacing), _grid(l2, spacing)
    points = middle + a[:, None, None] * e1 + b[None, :, None] * e2
    m = points.shape[0] * points.shape[1]
    return points.reshape(-1, 3), np.tile(normal, (m, 1)), np.full(m, l1 * l2 / m)


def _box_distance(local, half) -> np.ndarray:
    q = np.abs(local) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def _blade_frames(settings):
    """Per blade (radial e_r, chord c, face normal n), unit vectors in the impeller frame."""
    a = math.radians(settings.pitch)
    for k in range(settings.blades):
        phi = 2.0 * math.pi * k / settings.blades
        radial = np.array([math.cos(phi), math.sin(phi), 0.0])
        tangent = np.array([-math.sin(phi), math.cos(phi), 0.0])
        up = np.array([0.0, 0.0, 1.0])
        yield radial, math.cos(a) * tangent + math.sin(a) * up, math.sin(a) * tangent - math.cos(a) * up


def _blade_extent(settings):
    """Radial start (inside the hub), middle radius, and half sizes along (e_r, c, n)."""
    start, tip = 0.25 * settings.hub_diameter, 0.5 * settings.diameter
    return 0.5 * (start + tip), np.array(
        [0.5 * (tip - start), 0.5 * settings.blade_width, 0.5 * settings.blade_thickness]
    )


def _blades(settings, spacing):
    middle, half = _blade_extent(settings)
    for radial, chord, normal in _blade_frames(settings):
        centre, axes = middle * radial, np.stack([radial, chord, normal])
        faces = []
        for k in range(3):  # the two faces across each box axis
            i, j = [a for a in range(3) if a != k]
            for side in (1.0, -1.0):
                faces.append(
                    _rectangle(
                        centre + side * half[k] * axes[k],
                        axes[i],
                        2 * half[i],
                        axes[j],
                        2 * half[j],
                        side * axes[k],
                        spacing,
                    )
                )
        positions, normals, areas = (np.concatenate(column) for column in zip(*faces))
        distance = lambda p, c=centre, a=axes: _box_distance((p - c) @ a.T, half)  # noqa: E731
        yield _Part(positions, normals, areas, distance, _box_capsules(centre, axes, half))


def _box_capsules(centre, axes, half) -> list:
    """Capsules along a blade's radial axis, one a piece of its chord (at most BLADE_PIECE
    thicknesses wide), each as wide as its piece's half diagonal: a thin plate's own capsule
    would be as wide as half its chord."""
    pieces = math.ceil(half[1] / (BLADE_PIECE * half[2]))
    radius = math.hypot(half[1] / pieces, half[2])
    along = half[0] * axes[0]
    middles = centre + np.outer(((np.arange(pieces) + 0.5) / pieces * 2.0 - 1.0) * half[1], axes[1])
    return [(m - along, m + along, radius) for m in middles]


def _vertical_cylinder(diameter, bottom, top, spacing, caps=True) -> _Part:
    """A cylinder about the z axis from z = bottom to top (markers from markers.cylinder_template,
    whose axis is body x)."""
    t = cylinder_template(diameter, top - bottom, spacing)
    keep = slice(None) if caps else np.abs(t.normals[:, 0]) < 0.5
    to_frame = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # frame (x, y, z) = body (y, z, x)
    positions = t.positions[keep].astype(np.float64) @ to_frame.T + [0.0, 0.0, 0.5 * (bottom + top)]
    normals = t.normals[keep].astype(np.float64) @ to_frame.T
    middle, half = 0.5 * (bottom + top), 0.5 * (top - bottom)

    def distance(p):
        q = np.stack([np.hypot(p[:, 0], p[:, 1]) - 0.5 * diameter, np.abs(p[:, 2] - middle) - half], axis=-1)
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)

    capsule = ((0.0, 0.0, bottom), (0.0, 0.0, top), 0.5 * diameter)
    return _Part(positions, normals, t.areas[keep].astype(np.float64), distance, [capsule])


def _parts(settings, spacing) -> list:
    s = settings
    lid = s.lid - s.centre[2]  # the top wall, in the impeller frame
    hub = _vertical_cylinder(s.hub_diameter, -0.5 * s.hub_height, 0.5 * s.hub_height, spacing)
    # the shaft starts at the hub centre (its foot lies inside the hub) and has no cap at the lid
    shaft = _vertical_cylinder(s.shaft_diameter, 0.0, lid, spacing, caps=False)
    return [hub, shaft, *_blades(s, spacing)]


def impeller_markers(settings, spacing: float) -> ImpellerMarkers:
    """Markers on the surface of the union of blades, hub and shaft, about `spacing` apart."""
    parts = _parts(settings, spacing)
    kept = []
    for i, part in enumerate(parts):
        outside = np.ones(len(part.areas), dtype=bool)
        for j, other in enumerate(parts):
            if j != i:
                outside &= other.distance(part.positions) >= -CULL
        kept.append((part.positions[outside], part.normals[outside], part.areas[outside]))
    positions, normals, areas = (np.concatenate(column) for column in zip(*kept))
    return ImpellerMarkers(positions, normals, areas)


def impeller_capsules(settings) -> list:
    """Capsules (a, b, radius), impeller frame, whose union encloses the impeller: the hub's and
    the shaft's about the axis, and each blade's chord pieces (`_box_capsules`); their radii
    CAPSULE_MARGIN wider."""
    return [(a, b, radius + CAPSULE_MARGIN) for part in _parts(settings, 1.0) for a, b, radius in part.capsules]


def impeller_distance(settings, points) -> np.ndarray:
    """Signed distance of points (m, 3), impeller frame, to the impeller's surface (< 0 inside)."""
    points = np.atleast_2d(points)
    return np.min([part.distance(points) for part in _parts(settings, 1.0)], axis=0)


def impeller_mesh(settings) -> tuple:
    """Playback mesh in the impeller frame: points (m, 3), face vertex counts, face vertex indices.
    Blades are boxes; hub and shaft MESH_SIDES-gon prisms."""
    points, counts, indices = [], [], []

    def add(corners, faces):
        base = sum(len(p) for p in points)
        points.append(corners)
        for face in faces:
            counts.append(len(face))
            indices.extend(base + v for v in face)

    box_faces = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    middle, half = _blade_extent(settings)
    for radial, chord, normal in _blade_frames(settings):
        signs = np.array([[(c >> k) & 1 for k in range(3)] for c in range(8)]) * 2.0 - 1.0
        add(middle * radial + (signs * half) @ np.stack([radial, chord, normal]), box_faces)
    angle = 2.0 * np.pi * np.arange(MESH_SIDES) / MESH_SIDES
    ring = np.stack([np.cos(angle), np.sin(angle), np.zeros(MESH_SIDES)], axis=-1)
    side = [(k, (k + 1) % MESH_SIDES, MESH_SIDES + (k + 1) % MESH_SIDES, MESH_SIDES + k) for k in range(MESH_SIDES)]
    caps = [tuple(range(MESH_SIDES - 1, -1, -1)), tuple(range(MESH_SIDES, 2 * MESH_SIDES))]
    lid = settings.lid - settings.centre[2]
    for diameter, bottom, top in (
        (settings.hub_diameter, -0.5 * settings.hub_height, 0.5 * settings.hub_height),
        (settings.shaft_diameter, 0.5 * settings.hub_height, lid),
    ):
        r = 0.5 * diameter * ring
        add(np.concatenate([r + [0.0, 0.0, bottom], r + [0.0, 0.0, top]]), side + caps)
    return np.concatenate(points), np.array(counts), np.array(indices)


def impeller_gaps(settings, particles) -> np.ndarray:
    """Per particle: how close its axis (sampled OVERLAP_SAMPLING cells apart) comes to the
    impeller's surface, less its radius; below 0 the impeller starts inside it or cuts through it."""
    p = particles
    half = 0.0 if p.length is None else 0.5 * p.length
    along = np.linspace(-half, half, max(2, math.ceil(2.0 * half / OVERLAP_SAMPLING) + 1))
    axis_points = p.positions[:, None, :] + along[None, :, None] * p.axes[:, None, :] - np.asarray(settings.centre)
    return impeller_distance(settings, axis_points.reshape(-1, 3)).reshape(p.count, -1).min(axis=1) - 0.5 * p.diameter


def check_clear_of_particles(scene):
    """SceneError naming the first particle that the impeller would start inside of or cut
    through (`impeller_gaps`)."""
    s, p = scene.impeller, scene.particles
    if s is None or p is None:
        return
    gap = impeller_gaps(s, p)
    if (gap < 0.0).any():
        i = int(np.flatnonzero(gap < 0.0)[0])
        raise SceneError(
            f"particle {i} (centre {np.round(p.positions[i], 2).tolist()}) overlaps the impeller at the start "
            f"({-gap[i]:.3g} cells into it): start a tank from a settled bed (warpfib bed, then warpfib run SCENE "
            "--from-bed BED) or place the particles clear of the impeller"
        )


def compact(row: dict) -> dict:
    """The row with float64 arrays in float32 (positions to ~1e-5 cells in a 250-cell tank),
    so that the series of hundreds of cylinders over hundreds of revolutions stays small."""
    return {
        k: v.astype(np.float32) if isinstance(v, np.ndarray) and v.ndim and v.dtype == np.float64 else v
        for k, v in row.items()
    }


class Impeller:
    """The impeller's markers on a device, placed every step at the prescribed angle, and the
    torque on it.

    On its own it holds its marker arrays; `share` puts them after the particles' in arrays the
    immersed boundary forces all at once; `append_ranges` (needed before the first torque
    record) adds its markers to the immersed boundary's. retraction: how far the markers sit
    inside the surface. history: steps of torque kept between reads (the output interval).
    marker_speed: the fastest a marker moves (cells a step), the contacts' obstacle_speed.
    clock: the device's step count (a one-int array, kernels/clock.py), the step the markers
    are placed at [one of its own, at 0].
    """

    def __init__(self, settings, spacing: float, retraction: float, device, history: int, clock=None):
        self.settings = s = settings
        self.device = d = wp.get_device(device)
        markers = impeller_markers(s, spacing)
        self.count = markers.count
        self.areas = markers.areas.astype(np.float32)
        self.centre = tuple(float(c) for c in s.centre)
        self._template_position = wp.array(
            (markers.positions - retraction * markers.normals).astype(np.float32), dtype=wp.vec3, device=d
        )
        self._template_normal = wp.array(markers.normals.astype(np.float32), dtype=wp.vec3, device=d)
        # bounding capsules of the true surface for the contact search, placed with the markers
        self._template_capsules = capsule_array(impeller_capsules(s), d)
        self.capsules = wp.zeros_like(self._template_capsules)
        n, ramp = s.revolutions_per_step, s.ramp_steps
        self.marker_speed = angular_speed(n, ramp, ramp) * float(np.hypot(*markers.positions[:, :2].T).max())
        self.clock = wp.zeros(1, dtype=int, device=d) if clock is None else clock
        drive = self._drive = kernels.Drive()
        drive.centre, drive.clock, drive.ramp = wp.vec3(*self.centre), self.clock, ramp
        drive.rate = 2.0 * math.pi * n  # ω after the ramp (rad/step), the factor `turned` starts with
        self.history = wp.zeros((int(history), 2), dtype=float, device=d)
        self._cursor = wp.zeros(2, dtype=int, device=d)  # the row of this step, the rows since the last read
        self.retraction = retraction
        self.share(0, 0)

    def share(self, leading: int, bodies: int) -> tuple:
        """Arrays (position, normal, velocity) of `leading` particle markers followed by the
        impeller's, which it places in their tail (`forcing_position`, `forcing_velocity`: all of
        them, as the immersed boundary forces them); the load ranges' `centres` become the
        `bodies` particles' (copied in by the forcing each step) and then the impeller's centre."""
        d = self.device
        full = tuple(wp.zeros(leading + self.count, dtype=wp.vec3, device=d) for _ in range(3))
        self.position, self.normal, self.velocity = (a[leading:] for a in full)
        placed = self._placed = Placed()
        placed.position, placed.normal, placed.velocity = self.position, self.normal, self.velocity
        self.centres = wp.array([self.centre] * (bodies + 1), dtype=wp.vec3, device=d)
        self.forcing_position, self.forcing_velocity = full[0], full[2]
        self._bodies = bodies
        return full

    def append_ranges(self, weight, segment_start, segment_body) -> tuple:
        """The immersed boundary's marker weights and load ranges with the impeller's appended:
        ranges of LOAD_RANGE markers whose centre is the impeller's (index `bodies` of `share`)."""
        leading = len(weight)
        self.first_range = len(segment_body)
        starts = leading + np.arange(LOAD_RANGE, self.count, LOAD_RANGE)
        self.n_ranges = len(starts) + 1
        return (
            np.concatenate([weight, self.areas]),
            np.concatenate([segment_start, starts, [leading + self.count]]).astype(np.int64),
            np.concatenate([segment_body, np.full(self.n_ranges, self._bodies)]).astype(np.int64),
        )

    def node_bound(self) -> int:
        """Stencil nodes the impeller's markers can touch: at most 8 each (the trilinear stencil)."""
        return 8 * self.count

    def obstacle(self) -> Obstacle:
        """The impeller as the contacts' obstacle."""
        return Obstacle(self.position, self.normal, self.velocity, self.centre, self.capsules, self.retraction)

    def place(self):
        """The markers and bounding capsules at the angle and speed of the clock's step."""
        markers = [self._template_position, self._template_normal, self._drive, self._placed]
        wp.launch(kernels.place_impeller, self.count, markers, device=self.device)
        capsules = [self._template_capsules, self._drive, self.capsules]
        wp.launch(kernels.place_capsules, self.capsules.shape[0], capsules, device=self.device)

    def record_fluid_torque(self, segment_torque: wp.array):
        """Start this step's torque record with the fluid's (the IB's segment_torque, about the centres)."""
        wp.launch(
            kernels.record_fluid_torque,
            1,
            [segment_torque, self.first_range, self.n_ranges, self.history, self._cursor],
            device=self.device,
        )

    def add_solids_torque(self, total_torque: wp.array, weight: float):
        """Add a contact sub-step's torque on the impeller (Contacts.obstacle_total_torque)."""
        wp.launch(
            kernels.add_solids_torque, 1, [total_torque, float(weight), self.history, self._cursor], device=self.device
        )

    def drive_torque(self) -> np.ndarray:
        """(k, 2) drive torque (fluid, solids) of each step recorded since the last read, oldest
        first (the last `history` steps if there were more); then forgets them."""
        rows = self.history.shape[0]
        slot, recorded = self._read_cursor()
        history = self.history.numpy().astype(np.float64)
        if recorded <= rows:
            history = history[:recorded]
        else:
            history = np.roll(history, -(slot + 1), axis=0)
        self._cursor.assign(np.array([slot, 0], dtype=np.int32))
        return -history

    def _read_cursor(self) -> tuple:
        """(slot, recorded) from the device."""
        slot, recorded = (int(v) for v in self._cursor.numpy())
        return slot, recorded

    def observables(self, step: int) -> dict:
        """Series entries: revolutions turned, the ramped speed (impeller_speed, revolutions per
        step), the drive torques and power numbers averaged over the steps since the last output,
        and those torques per step (NaN past the steps there were)."""
        s = self.settings
        drive = self.drive_torque()
        per_step = np.full(self.history.shape, np.nan, dtype=np.float32)
        per_step[: len(drive)] = drive
        mean = drive.mean(axis=0) if len(drive) else np.full(2, np.nan)
        n, ramp = s.revolutions_per_step, s.ramp_steps
        po = units.power_number(mean, n, s.diameter)
        return {
            "impeller_revolutions": np.float64(turned(n, ramp, step) / (2.0 * math.pi)),
            "impeller_speed": np.float64(angular_speed(n, ramp, step) / (2.0 * math.pi)),
            "torque_fluid": np.float64(mean[0]),
            "torque_solids": np.float64(mean[1]),
            "power_number_fluid": np.float64(po[0]),
            "power_number_solids": np.float64(po[1]),
            "power_number": np.float64(po.sum()),
            "torque_steps": per_step,
        }

    def state(self) -> dict:
        slot, recorded = self._read_cursor()
        return {
            "impeller/torque_history": self.history.numpy().copy(),
            "impeller/recorded": np.int64(recorded),
            "impeller/slot": np.int64(slot),
        }

    def load_state(self, state: dict):
        self.history.assign(state["impeller/torque_history"])
        self._cursor.assign(np.array([state["impeller/slot"], state["impeller/recorded"]], dtype=np.int32))
