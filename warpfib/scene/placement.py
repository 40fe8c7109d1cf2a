"""Particle poses: quaternion helpers, gaps between capsules and to walls, listed-pose checks and
random non-overlapping placement. Pairs are found through a cell list, so checking or placing n
particles costs about n, not n^2, gap evaluations."""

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
PLACEMENT_TRIES = 32768  # random poses in a row that find no room before random placement gives up
PLACEMENT_BUDGET = 2**21  # random poses in all before random placement gives up (1-10 us each)
# Random sequential placement jams below this fraction of the domain filled by the particles
# grown by half their clearance (spheres jam at 0.38); beyond it, refused before trying.
PACKING_LIMIT = 0.4
PLACEMENT_ROUND = 1024  # poses drawn and tested together
PAIR_CHUNK = 4096  # particles whose neighbours one numpy call measures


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

    def reach(self, gap: float) -> float:
        """Centre distance beyond which two particles are at least `gap` apart (capsule bound)."""
        return 2.0 * (self.half_axis + self.radius) + gap

    def nearest(self, delta) -> np.ndarray:
        """Centre differences (..., 3) taken to their nearest periodic image."""
        if not self.periodic.any():
            return delta
        return delta - self.periodic * self.box * np.round(delta / self.box)

    def half_extents(self, axes) -> np.ndarray:
        """(n, 3) half sizes of the bounding boxes of particles with unit axes (n, 3)."""
        a = np.abs(axes)
        return a * self.half_axis + self.radius * np.sqrt(np.clip(1.0 - a * a, 0.0, None))

    def gaps(self, centres, axes, other_centres, other_axes) -> np.ndarray:
        """Surface gaps (axis distance minus d) between particles (..., 3) and others (..., 3),
        broadcast against each other."""
        nearest = self.nearest(other_centres - centres)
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

    def neighbour_gaps(self, centres, axes, others, positions, other_axes, gap: float) -> np.ndarray:
        """Gaps (m, k) between particles (m, 3) and the candidates others (m, k) (indices into
        positions / other_axes, -1 for none); inf where there is no candidate or the centres are
        too far apart for a gap below `gap`."""
        delta = self.nearest(positions[others] - centres[:, None])  # -1 reads the last row: masked next
        near = (others >= 0) & (dot(delta, delta) < self.reach(gap) ** 2)
        row, col = np.nonzero(near)
        partner = others[row, col]
        out = np.full(others.shape, np.inf)
        out[row, col] = self.gaps(centres[row], axes[row], positions[partner], other_axes[partner])
        return out

    def close_pairs(self, centres, axes, gap: float) -> list:
        """(i, j, g) for every pair i < j closer than `gap` (g < gap), in order of i, then j."""
        cells = CellList(self, self.reach(gap), len(centres))
        cells.add(np.arange(len(centres)), centres)
        pairs = []
        for start in range(0, len(centres), PAIR_CHUNK):
            mine = np.arange(start, min(start + PAIR_CHUNK, len(centres)))
            others = cells.near(centres[mine])
            others[others <= mine[:, None]] = -1  # each pair once
            gaps = self.neighbour_gaps(centres[mine], axes[mine], others, centres, axes, gap)
            row, col = np.nonzero(gaps < gap)
            pairs += [(int(mine[r]), int(others[r, c]), float(gaps[r, c])) for r, c in zip(row, col)]
        return sorted(pairs)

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


class CellList:
    """Particle centres binned into cells at least `reach` wide (and no more cells than about
    `expected` particles), so the particles within reach of a point lie in its own cell and the
    26 around it, wrapped on periodic axes. A cell's slots start at 4 and double as it fills."""

    def __init__(self, geometry: Geometry, reach: float, expected: int):
        box, self.periodic = geometry.box, geometry.periodic
        width = max(reach, (float(np.prod(box)) / max(expected, 1)) ** (1.0 / 3.0))
        self.n = np.maximum(1, np.floor(box / width)).astype(np.int64)
        self.width = box / self.n
        self.empty = int(np.prod(self.n))  # the row of a cell beyond a wall: never filled
        # Neighbour offsets per axis, each cell once: two cells along a periodic axis are both
        # neighbours of each other, one is its own.
        steps = [(-1, 0, 1) if n > 2 or not wrap else (0, 1)[:n] for n, wrap in zip(self.n, self.periodic)]
        offsets = np.array(list(itertools.product(*steps)), dtype=np.int64)
        x, y, z = np.meshgrid(*(np.arange(n) for n in self.n), indexing="ij")
        cells = np.stack([x.T, y.T, z.T], axis=-1).reshape(-1, 3)  # in row order: x fastest
        self.around = self._rows(cells[:, None, :] + offsets)  # (cells, k) rows of each cell's neighbourhood
        self.slots = np.full((self.empty + 1, 4), -1, dtype=np.int64)
        self.fill = np.zeros(self.empty + 1, dtype=np.int64)

    def _rows(self, cells) -> np.ndarray:
        """Row of each cell (..., 3), wrapped on periodic axes; cells beyond a wall: the empty row."""
        wrapped = np.where(self.periodic, cells % self.n, cells)
        inside = np.all((wrapped >= 0) & (wrapped < self.n), axis=-1)
        row = (wrapped[..., 2] * self.n[1] + wrapped[..., 1]) * self.n[0] + wrapped[..., 0]
        return np.where(inside, row, self.empty)

    def _home(self, centres) -> np.ndarray:
        """(m,) row of the cell holding each of centres (m, 3), which lie in the box."""
        cell = np.clip((centres / self.width).astype(np.int64), 0, self.n - 1)
        return (cell[:, 2] * self.n[1] + cell[:, 1]) * self.n[0] + cell[:, 0]

    def add(self, indices, centres):
        """File particles `indices` (m,) at `centres` (m, 3)."""
        for index, row in zip(indices, self._home(centres)):
            if self.fill[row] == self.slots.shape[1]:
                self.slots = np.pad(self.slots, ((0, 0), (0, self.slots.shape[1])), constant_values=-1)
            self.slots[row, self.fill[row]] = index
            self.fill[row] += 1

    def near(self, centres) -> np.ndarray:
        """(m, k) indices of the particles filed in the cells around each of centres (m, 3), -1 padded."""
        return self.slots[self.around[self._home(centres)]].reshape(len(centres), -1)


def proximity_warnings(particles, domain) -> list:
    geometry, notes = Geometry(particles, domain), []
    close = [(gap, i, j) for i, j, gap in geometry.close_pairs(particles.positions, particles.axes, NEAR)]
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
    for i, j, gap in geometry.close_pairs(positions, axes, 0.0)[:1]:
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
                f"{gap[face]:.4g} cells from the {FACES[face]} wall"
                if np.isfinite(gap[face])
                else "not facing any wall"
            )
            raise SceneError(
                f"particles.clamp = true is not allowed for {entry.path}: its clamped end (body x1 = -l/2, "
                f"centre {end}) is {where}; a clamped end must lie within {CLAMP_REACH:g} cell of a wall, "
                "the cylinder pointing away from it"
            )


def random_poses(count, seed, body, domain, clearance) -> tuple:
    """Random sequential placement, PLACEMENT_ROUND tries at a time: a round draws that many
    random poses, keeps those clear of walls and of the particles placed so far (through a
    cell list), then takes them in order, each unless it comes too close to one taken before
    it: the same outcome as trying them one after another. Gives up once PLACEMENT_TRIES tries
    in a row found no room, or PLACEMENT_BUDGET tries in all."""
    geometry, rng = Geometry(body, domain), np.random.default_rng(seed)
    grown = geometry.radius + 0.5 * clearance  # grown capsules of clear particles do not overlap
    packing = count * np.pi * grown**2 * (2.0 * geometry.half_axis + 4.0 / 3.0 * grown) / domain.volume
    if packing > PACKING_LIMIT:
        raise SceneError(
            f"particles.count = {count} is not allowed here: grown by half their clearance of {clearance:g} cell(s), "
            f"the particles would fill {packing:.3g} of the domain, and random placement jams below {PACKING_LIMIT:g} "
            "(spheres at 0.38); enlarge the domain or lower particles.count"
        )
    box, walled = geometry.box, ~domain.periodic
    cells = CellList(geometry, geometry.reach(clearance), count)
    positions, quaternions, axes = np.zeros((count, 3)), np.zeros((count, 4)), np.zeros((count, 3))
    placed = failed = tried = 0
    while placed < count:
        q = random_quaternions(rng, PLACEMENT_ROUND)
        a = body_x(q)
        half = geometry.half_extents(a) + clearance
        low, high = np.where(walled, half, 0.0), np.where(walled, box - half, box)
        free = np.all(low <= high, axis=1) & np.all(walled | (2.0 * half <= box), axis=1)  # clear of own image
        centres = low + rng.random((PLACEMENT_ROUND, 3)) * (high - low)
        if placed:
            gaps = geometry.neighbour_gaps(centres, a, cells.near(centres), positions, axes, clearance)
            free &= gaps.min(axis=1) >= clearance
        # Only the first few free poses are looked at: the ones the round still needs, and as many
        # again for those a pose before them takes the room of; the rest are dropped untried.
        need = count - placed
        tries = np.flatnonzero(free)[: 2 * need]
        used = tries[-1] + 1 if len(tries) == 2 * need else PLACEMENT_ROUND
        taken = np.ones(len(tries), dtype=bool)
        for i, j, _ in sorted(geometry.close_pairs(centres[tries], a[tries], clearance), key=lambda pair: pair[1]):
            taken[j] &= not taken[i]  # i < j is settled by then: pairs come in order of j
        new = tries[taken][:need]
        failed = used - 1 - new[-1] if len(new) else failed + used
        tried += used
        end = placed + len(new)
        positions[placed:end], quaternions[placed:end], axes[placed:end] = centres[new], q[new], a[new]
        cells.add(np.arange(placed, end), centres[new])
        placed = end
        if placed < count and (failed >= PLACEMENT_TRIES or tried >= PLACEMENT_BUDGET):
            fraction = units.solids_fraction(placed, body.volume, domain.volume)
            why = f"{failed} random tries in a row" if failed >= PLACEMENT_TRIES else f"all {tried} random tries"
            raise SceneError(
                f"particles.count = {count} is not allowed here: after {placed} particles (solids fraction {fraction:.3g}) "
                f"{why} found no room for the next one, {clearance:g} cell(s) clear of walls and particles; enlarge "
                "the domain or lower particles.count"
            )
    return positions, quaternions
