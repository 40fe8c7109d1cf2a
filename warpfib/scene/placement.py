"""Particle poses: quaternion helpers, gaps between capsules and to walls, listed-pose checks and
random non-overlapping placement."""

import itertools

import numpy as np

from warpfib import units
from warpfib.kernels.lattice import FACES
from warpfib.scene.tables import SceneError, show

AXES = "xyz"
NEAR = 1.0  # cells: closer surfaces get contact/lubrication forces at once, so `check` warns
# cells: a listed particle may reach this far past a wall, as the bounding box's sqrt(1 - a^2)
# turns round-off of 1e-16 in an axis along a wall normal into 1e-8 (a clamped end is flush)
ROUND_OFF = 1e-6
# cells: a clamped end may sit at most this far from its wall; flush is 0, the halfway
# bounce-back wall lying on the grid face. Farther, a resolved gap opens under the "clamp".
CLAMP_REACH = 1.0
PLACEMENT_TRIES = 32768  # random poses per particle before random placement gives up
PLACEMENT_BATCH = 32  # poses tested per numpy call


def dot(u, v) -> np.ndarray:
    return np.einsum("...k,...k->...", u, v)


def body_x(quaternions) -> np.ndarray:
    """World direction of the body x axis for (n, 4) quaternions (x, y, z, w)."""
    x, y, z, w = np.asarray(quaternions, dtype=np.float64).T
    return np.stack([1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)], axis=-1)


def quaternion_along(axis) -> np.ndarray:
    """Shortest rotation taking the body x axis onto the unit vector `axis`."""
    if axis[0] < -1.0 + 1e-12:
        return np.array([0.0, 0.0, 1.0, 0.0])  # half turn about z
    q = np.array([0.0, -axis[2], axis[1], 1.0 + axis[0]])
    return q / np.linalg.norm(q)


def random_quaternions(rng, count) -> np.ndarray:
    """(count, 4) uniform random rotations (Shoemake 1992)."""
    u1, u2, u3 = rng.random((3, count))
    a, b = np.sqrt(1.0 - u1), np.sqrt(u1)
    u2, u3 = 2.0 * np.pi * u2, 2.0 * np.pi * u3
    return np.stack([a * np.sin(u2), a * np.cos(u2), b * np.sin(u3), b * np.cos(u3)], axis=-1)


class Geometry:
    """Gaps between particles (their axis capsules, conservative near cylinder end caps) and to
    walls (their exact bounding boxes) in one domain. On periodic axes a pair is measured over
    the nearest image of its centres and that image's two neighbours, as long particles can
    come closest through a neighbour."""

    def __init__(self, particles, domain):
        self.radius = 0.5 * particles.diameter
        self.half_axis = 0.0 if particles.length is None else 0.5 * particles.length
        self.box = np.array(domain.shape, dtype=np.float64)
        self.periodic = domain.periodic
        steps = [(-1, 0, 1) if wrap else (0,) for wrap in self.periodic]
        self.image_shifts = np.array(list(itertools.product(*steps))) * self.box

    def half_extents(self, axes) -> np.ndarray:
        """(n, 3) half sizes of the bounding boxes of particles with unit axes (n, 3)."""
        a = np.abs(axes)
        return a * self.half_axis + self.radius * np.sqrt(np.clip(1.0 - a * a, 0.0, None))

    def gaps(self, centres, axes, other_centres, other_axes) -> np.ndarray:
        """Surface gaps (axis distance minus d) between particles (..., 3) and others (..., 3),
        broadcast against each other."""
        nearest = other_centres - centres
        nearest = nearest - self.periodic * self.box * np.round(nearest / self.box)
        distances = [self._axis_distance(nearest + shift, axes, other_axes) for shift in self.image_shifts]
        return np.min(distances, axis=0) - 2.0 * self.radius

    def _axis_distance(self, delta, axes, other_axes) -> np.ndarray:
        """Distance between the axis segments of particles whose centres differ by delta."""
        b = dot(axes, other_axes)
        d1, e = -dot(delta, axes), -dot(delta, other_axes)
        parallel = 1.0 - b * b < 1e-12
        s = np.where(parallel, 0.0, (b * e - d1) / np.where(parallel, 1.0, 1.0 - b * b))
        h = self.half_axis
        s = np.clip(s, -h, h)
        t = np.clip(e + b * s, -h, h)
        s = np.clip(b * t - d1, -h, h)
        return np.linalg.norm(-delta + s[..., None] * axes - t[..., None] * other_axes, axis=-1)

    def pair_gaps(self, centres, axes) -> list:
        """(i, j, gap) for every pair i < j."""
        pairs = []
        for i in range(len(centres) - 1):
            gaps = self.gaps(centres[i], axes[i], centres[i + 1 :], axes[i + 1 :])
            pairs += [(i, j, float(gap)) for j, gap in enumerate(gaps, start=i + 1)]
        return pairs

    def clamp_gaps(self, centres, axes) -> np.ndarray:
        """(n, 6) distance from each cylinder's end centre at body x1 = -l/2 to each face in FACES
        order; inf on periodic axes and for faces the cylinder does not point away from."""
        end = centres - self.half_axis * axes
        gaps = np.stack([end, self.box - end], axis=-1).reshape(len(centres), 6)
        away = np.stack([axes, -axes], axis=-1).reshape(len(centres), 6)  # axis along each inward normal
        gaps[:, np.repeat(self.periodic, 2)] = np.inf
        gaps[away <= 0.0] = np.inf
        return gaps

    def wall_gaps(self, centres, axes) -> np.ndarray:
        """(n, 6) gap to each face in FACES order; inf on periodic axes."""
        half = self.half_extents(axes)
        gaps = np.stack([centres - half, self.box - centres - half], axis=-1).reshape(len(centres), 6)
        gaps[:, np.repeat(self.periodic, 2)] = np.inf
        return gaps


def proximity_warnings(particles, domain) -> list:
    geometry, notes = Geometry(particles, domain), []
    close = [(gap, i, j) for i, j, gap in geometry.pair_gaps(particles.positions, particles.axes) if gap < NEAR]
    if close:
        gap, i, j = min(close)
        notes.append(
            f"{len(close)} particle pair(s) closer than {NEAR:g} cell (closest: particles {i} and {j}, "
            f"{gap:.3g} cells apart): contact forces act from the first step"
        )
    walls = geometry.wall_gaps(particles.positions, particles.axes)
    if particles.clamp:  # a clamped end touches its wall by design
        clamped = np.argmin(geometry.clamp_gaps(particles.positions, particles.axes), axis=1)
        walls[np.arange(particles.count), clamped] = np.inf
    near_wall = np.flatnonzero(walls.min(axis=1) < NEAR)
    if near_wall.size:
        i, face = np.unravel_index(np.argmin(walls), walls.shape)
        notes.append(
            f"{near_wall.size} particle(s) closer than {NEAR:g} cell to a wall (closest: particle {i}, "
            f"{walls[i, face]:.3g} cells from the {FACES[face]} wall): contact forces act from the first step"
        )
    return notes


def check_listed_poses(entries, body, domain, positions, axes):
    geometry = Geometry(body, domain)
    half = geometry.half_extents(axes)
    for entry, centre, half_size in zip(entries, positions, half):
        for k, axis in enumerate(AXES):
            n = domain.shape[k]
            if domain.periodic[k] and not 0.0 <= centre[k] < n:
                raise entry.bad("position", f"inside the domain: on the periodic {axis} axis 0 <= {axis} < {n}")
            if domain.periodic[k] and 2.0 * half_size[k] >= n:
                raise SceneError(
                    f"{entry.path} spans {2.0 * half_size[k]:.4g} cells along the periodic {axis} axis of {n} cells "
                    "and touches its own periodic image; lengthen the domain or turn the particle"
                )
            low, high = centre[k] - half_size[k], centre[k] + half_size[k]
            if not domain.periodic[k] and (low < -ROUND_OFF or high > n + ROUND_OFF):
                span = f" (the {body.shape} spans {axis} = {low:.4g}..{high:.4g})"
                raise entry.bad("position", f"inside the domain, 0..{n} along {axis}", span)
    for i, j, gap in geometry.pair_gaps(positions, axes):
        if gap < 0.0:
            apart = "their axes come" if body.length is not None else "their centres are"
            raise SceneError(
                f"{entries[i].path} and {entries[j].path} overlap: {apart} {gap + body.diameter:.4g} cells apart, "
                f"less than particles.diameter = {body.diameter:g}"
            )


def check_clamps(entries, body, domain, positions, axes):
    gaps = Geometry(body, domain).clamp_gaps(positions, axes)
    for entry, centre, axis, gap in zip(entries, positions, axes, gaps):
        face = int(np.argmin(gap))
        if gap[face] > CLAMP_REACH:
            end = show([round(v, 4) for v in centre - 0.5 * body.length * axis])
            where = (
                f"{gap[face]:.4g} cells from the {FACES[face]} wall" if np.isfinite(gap[face])
                else "not facing any wall"
            )  # fmt: skip
            raise SceneError(
                f"particles.clamp = true is not allowed for {entry.path}: its clamped end (body x1 = -l/2, "
                f"centre {end}) is {where}; a clamped end must lie within {CLAMP_REACH:g} cell of a wall, "
                "the cylinder pointing away from it"
            )


def random_poses(count, seed, body, domain, clearance) -> tuple:
    """Random sequential placement: each particle gets PLACEMENT_TRIES random poses, drawn in
    batches so one numpy call tests a batch against every particle placed so far."""
    geometry, rng = Geometry(body, domain), np.random.default_rng(seed)
    box, walled = geometry.box, ~domain.periodic
    positions, quaternions, axes = np.empty((count, 3)), np.empty((count, 4)), np.empty((count, 3))
    for i in range(count):
        for _ in range(PLACEMENT_TRIES // PLACEMENT_BATCH):
            q = random_quaternions(rng, PLACEMENT_BATCH)
            a = body_x(q)
            half = geometry.half_extents(a) + clearance
            low, high = np.where(walled, half, 0.0), np.where(walled, box - half, box)
            free = np.all(low <= high, axis=1) & np.all(walled | (2.0 * half <= box), axis=1)  # clear of own image
            centres = low + rng.random((PLACEMENT_BATCH, 3)) * (high - low)
            if i > 0:
                gaps = geometry.gaps(centres[:, None], a[:, None], positions[None, :i], axes[None, :i])
                free &= gaps.min(axis=1) >= clearance
            if free.any():
                k = np.argmax(free)
                positions[i], quaternions[i], axes[i] = centres[k], q[k], a[k]
                break
        else:
            fraction = units.solids_fraction(i, body.volume, domain.volume)
            raise SceneError(
                f"particles.count = {count} is not allowed here: after {i} particles (solids fraction {fraction:.3g}) "
                f"{PLACEMENT_TRIES} random tries found no room for the next one, {clearance:g} cell(s) clear of "
                "walls and particles; enlarge the domain or lower particles.count"
            )
    return positions, quaternions
