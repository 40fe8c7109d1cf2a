"""Marker contacts (Derksen 2020 Table 2): approach paths of patches, cylinders and walls,
momentum balance over dense random markers, grid pairs against brute force, pair-list overflow,
the pre-check that skips far bodies; moving bodies: no tunnelling at the speeds contacts allow,
every pair within reach listed by the adaptive search, deep overlaps pushed apart, nothing read
back from the device in a step; the [contacts] scene keys."""

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import warp as wp

from warpfib.bodies import RigidBodies, cylinder_inertia, pose, segment_ranges
from warpfib.contacts import ContactOverflowError, Contacts, Obstacle, template_capsule
from warpfib.markers import MarkerSet, MarkerTemplate, cylinder_template, sphere_template
from warpfib.scene import ContactSettings, Scene, SceneError
from warpfib.scene.checks import MAX_CLOSING_SPEED
from warpfib.coupling import advance_in_contact, body_loads
from warpfib.simulation import Simulation

RETRACTION = 0.3
LAW = ContactSettings()
REACH = math.hypot(LAW.delta_d, LAW.lam)
IDENTITY = (0.0, 0.0, 0.0, 1.0)


def template_from(points, normals, retraction=RETRACTION) -> MarkerTemplate:
    """A template whose true surface points are `points`: markers sit `retraction` inside."""
    points, normals = np.asarray(points, np.float64), np.asarray(normals, np.float64)
    m = len(points)
    return MarkerTemplate(points - retraction * normals, normals, np.ones(m), np.zeros(m), 1, 1.0, "test", 1.0, 1.0)


def patch(sign, n=7, spacing=0.5) -> MarkerTemplate:
    """A flat square of n x n markers in the body plane x = 0 with normal (sign, 0, 0)."""
    g = (np.arange(n) - 0.5 * (n - 1)) * spacing
    y, z = np.meshgrid(g, g, indexing="ij")
    points = np.column_stack([np.zeros(n * n), y.ravel(), z.ravel()])
    return template_from(points, np.tile([sign, 0.0, 0.0], (n * n, 1)))


def retracted(template) -> MarkerTemplate:
    """The template's markers moved RETRACTION inside, as the immersed boundary uses them."""
    return dataclasses.replace(template, positions=template.positions - RETRACTION * template.normals)


class Bodies:
    """Bodies of a MarkerSet with poses and velocities, placed and handed to Contacts."""

    def __init__(self, templates, size, periodic=(False, False, False), device="cpu", **options):
        self.markers = MarkerSet([(t, b) for b, t in enumerate(templates)], device)
        self.n = len(templates)
        self.device = device
        self.contacts = Contacts(self.markers, size, periodic, RETRACTION, **options)

    def step(self, positions, quats=None, velocities=None, omegas=None, wall_velocity=None):
        n, d = self.n, self.device

        def upload(values, default, dtype):
            values = np.tile(default, (n, 1)) if values is None else np.asarray(values)
            return wp.array(values.astype(np.float32), dtype=dtype, device=d)

        self.pos = upload(positions, (0.0, 0.0, 0.0), wp.vec3)
        self.quat = upload(quats, IDENTITY, wp.quat)
        still = (0.0, 0.0, 0.0)
        self.pose = pose(self.pos, self.quat, upload(velocities, still, wp.vec3), upload(omegas, still, wp.vec3))
        self.markers.place(self.pose)
        if wall_velocity is not None:
            wall_velocity = wp.array(np.asarray(wall_velocity, np.float32), dtype=wp.vec3, device=d)
        self.contacts.compute(self.pose, wall_velocity, search=True)
        return self.contacts.near_anything()

    def body_forces(self) -> np.ndarray:
        return self.contacts.segment_force.numpy().astype(np.float64)

    def torque_about_origin(self) -> np.ndarray:
        """Total torque about the world origin of all contact loads (particles and obstacle)."""
        c = self.contacts
        centres = self.pos.numpy().astype(np.float64)[self.markers.body.numpy()]
        f, t = c.marker_loads()
        total = t.sum(axis=0) + np.cross(centres, f).sum(axis=0)
        if c.obstacle is not None:
            fo, to = c.marker_loads(obstacle=True)
            total += to.sum(axis=0) + np.cross(np.asarray(c.obstacle.centre), fo).sum(axis=0)
        return total


def table2_normal_force(gap, lateral, approach_speed):
    """Force pushing two flat parallel patches apart, summed over their marker pairs (Table 2)."""
    lateral = lateral[lateral < LAW.lam]
    if gap >= LAW.delta_d:
        return 0.0
    w = (LAW.lam - lateral) / LAW.lam
    elastic = LAW.k * max(LAW.delta0 - gap, 0.0)
    lubrication = LAW.kn * (1.0 / max(gap, LAW.delta_sat) - 1.0 / LAW.delta_d) * approach_speed
    return float(np.sum(w * (elastic + lubrication)))


# ---------------------------------------------------------------------------------------------
# Approach paths


def test_flat_patches_follow_table2_along_an_approach(device):
    """Patch B (normal -x) approaches patch A (normal +x) at speed 0.01 while sliding along y at
    0.02, offset by (0.2, 0.1) laterally so the weights vary. Forces equal the Table 2 sum
    (rel. 1e-4: float32 positions), are equal and opposite, exactly zero beyond delta_d, and grow as
    the gap closes."""
    scene = Bodies([patch(+1.0), patch(-1.0)], (30, 30, 30), device=device)
    offset = np.array([0.0, 0.2, 0.1])
    a, b = scene.markers.templates[0], scene.markers.templates[1]
    ya, yb = (t.positions[:, 1:] + RETRACTION * t.normals[:, 1:] for t in (a, b))
    lateral = np.linalg.norm(yb[None, :, :] + offset[1:] - ya[:, None, :], axis=-1).ravel()
    slide, approach = 0.02, 0.01
    gaps = np.round(np.arange(1.3, -0.21, -0.05), 2)
    pushes = []
    for gap in gaps:
        scene.step([(15.0, 15.0, 15.0), (15.0 + gap, 15.2, 15.1)], velocities=[(0, 0, 0), (-approach, slide, 0)])
        f = scene.body_forces()
        np.testing.assert_allclose(f[0], -f[1], atol=1e-6 * (1.0 + np.abs(f).max()))
        expected = table2_normal_force(gap, lateral, approach)
        assert -f[0, 0] == pytest.approx(expected, rel=1e-4, abs=1e-5), gap
        if gap > LAW.delta_d:
            assert np.all(f == 0.0), gap
        else:
            factor = 1.0 / max(gap, LAW.delta_sat) - 1.0 / LAW.delta_d
            w = (LAW.lam - lateral[lateral < LAW.lam]) / LAW.lam
            assert f[0, 1] == pytest.approx(LAW.kt * factor * slide * w.sum(), rel=1e-4, abs=1e-6)  # A dragged along +y
        pushes.append(-f[0, 0])
    inside = np.array(pushes)[gaps < LAW.delta_d]
    assert np.all(inside > 0.0) and np.all(np.diff(inside) > 0.0)


def test_crossed_cylinders_push_apart_equal_and_opposite(device):
    """A cylinder (axis y) comes down at 0.01 onto one below it (axis x): the upper one is pushed
    up, harder as the gap closes; forces balance and the torques about the origin cancel."""
    cyl = retracted(cylinder_template(4.0, 6.0, spacing=0.5))
    scene = Bodies([cyl, cyl], (24, 24, 24), device=device)
    turn = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))  # body x onto world y
    pushes = []
    for gap in (1.5, 1.2, 0.9, 0.7, 0.5, 0.4, 0.3, 0.2, 0.1, 0.0, -0.1):
        scene.step(
            [(12.0, 12.0, 8.0), (12.0, 12.0, 12.0 + gap)], quats=[IDENTITY, turn], velocities=[(0, 0, 0), (0, 0, -0.01)]
        )
        f = scene.body_forces()
        scale = 1e-6 * (1.0 + np.abs(f).max())
        np.testing.assert_allclose(f[0] + f[1], 0.0, atol=scale)
        np.testing.assert_allclose(scene.torque_about_origin(), 0.0, atol=20.0 * scale)
        if gap >= LAW.delta_d + 0.2:  # curved surfaces: off-axis pairs see delta slightly below the gap
            assert np.all(f == 0.0)
        else:
            pushes.append(f[1, 2])
            assert abs(f[1, 0]) < 1e-3 * f[1, 2] and abs(f[1, 1]) < 1e-3 * f[1, 2]  # symmetric contact
    assert np.all(np.array(pushes) > 0.0) and np.all(np.diff(pushes) > 0.0)
    assert scene.contacts.diagnostics().smallest_gap < 0.0  # the last step overlaps


def test_loads_without_per_marker_records_are_the_same(device):
    """record_loads off (as a Simulation runs them): the same range sums bit for bit, the
    per-marker loads neither held nor readable."""
    cyl = retracted(cylinder_template(4.0, 6.0, spacing=0.5))
    turn = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    sums = []
    for record in (True, False):
        scene = Bodies([cyl, cyl], (24, 24, 24), device=device, record_loads=record)
        scene.step(
            [(12.0, 12.0, 8.0), (12.0, 12.0, 12.2)], quats=[IDENTITY, turn], velocities=[(0, 0, 0), (0, 0, -0.01)]
        )
        sums.append((scene.contacts.segment_force.numpy(), scene.contacts.segment_torque.numpy()))
    assert np.any(sums[0][0] != 0.0)
    for recorded, unrecorded in zip(*sums):
        np.testing.assert_array_equal(recorded, unrecorded)
    assert scene.contacts.force.shape[0] == 0
    with pytest.raises(RuntimeError, match="record_loads"):
        scene.contacts.marker_loads()


def test_skin_pairs_serve_moved_markers(device):
    """Pairs searched with a skin, reused after the bodies move (search=False), give the loads
    of a fresh search there, as long as no two markers closed in by more than the skin."""
    cyl = retracted(cylinder_template(4.0, 6.0, spacing=0.5))
    turn = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    before = [(12.0, 12.0, 8.0), (12.0, 12.0, 12.4)]
    after = [(12.0, 12.03, 8.04), (12.02, 12.0, 12.32)]  # the gap closes by 0.12 < skin 0.2
    reused = Bodies([cyl, cyl], (24, 24, 24), device=device, skin=0.2)
    fresh = Bodies([cyl, cyl], (24, 24, 24), device=device)
    reused.step(before, quats=[IDENTITY, turn])
    unmoved = reused.body_forces()
    reused.pos.assign(np.float32(after))
    moved = pose(reused.pos, reused.quat, *(wp.zeros(2, dtype=wp.vec3, device=device),) * 2)
    reused.markers.place(moved)
    reused.contacts.forces(moved)
    assert reused.contacts.near_anything()
    fresh.step(after, quats=[IDENTITY, turn])
    np.testing.assert_array_equal(reused.contacts.marker_loads()[0], fresh.contacts.marker_loads()[0])
    assert np.abs(fresh.body_forces()[1, 2]) > 1.5 * np.abs(unmoved[1, 2]) > 0.0
    assert reused.contacts.n_pairs > fresh.contacts.n_pairs


def test_cylinder_and_wall(device):
    """A cylinder (axis x) descends at 0.01 onto the z- wall: pushed up, zero from delta_d on,
    growing as the gap closes; the mirror image at the z+ wall is pushed down as hard (rel. 1e-4);
    a wall sliding along x drags it along +x."""
    cyl = retracted(cylinder_template(4.0, 6.0, spacing=0.5))
    scene = Bodies([cyl], (16, 12, 16), periodic=(False, True, False), device=device)
    pushes = []
    for gap in (1.5, 1.0, 0.9, 0.7, 0.5, 0.3, 0.2, 0.1, -0.1):
        touching = scene.step([(8.0, 6.0, 2.0 + gap)], velocities=[(0, 0, -0.01)])
        assert touching == (gap < REACH)  # the pre-check skips a body beyond reach of every wall
        f = scene.body_forces()[0]
        if gap >= LAW.delta_d:
            assert np.all(f == 0.0)
        else:
            pushes.append(f[2])
            assert abs(f[0]) < 1e-4 * f[2] and abs(f[1]) < 1e-4 * f[2]
    assert np.all(np.array(pushes) > 0.0) and np.all(np.diff(pushes) > 0.0)
    assert scene.contacts.diagnostics().wall_contacts > 0
    scene.step([(8.0, 6.0, 2.3)], velocities=[(0, 0, -0.01)])
    low = scene.body_forces()[0]
    scene.step([(8.0, 6.0, 16.0 - 2.3)], velocities=[(0, 0, 0.01)])  # the mirror image at the z+ wall
    np.testing.assert_allclose(scene.body_forces()[0], low * (1.0, 1.0, -1.0), rtol=1e-4, atol=1e-6 * low[2])
    sliding = np.zeros((6, 3))
    sliding[4] = (0.02, 0.0, 0.0)  # the z- face, FACES order x-, x+, y-, y+, z-, z+
    scene.step([(8.0, 6.0, 2.7)], wall_velocity=sliding)  # at rest, beyond delta0: lubrication only
    f = scene.body_forces()[0]
    assert f[0] > 0.0 and abs(f[2]) < 1e-6 * f[0]
    assert scene.contacts.n_pairs == 0  # one body, walls only: no marker pairs


def test_contact_across_a_periodic_face_matches_the_interior(device):
    """The same approach straddling the periodic x face gives the same forces (rel. 1e-5)."""
    scene = Bodies([patch(+1.0), patch(-1.0)], (20, 20, 20), periodic=(True, True, True), device=device)
    forces = []
    for x in (10.0, 19.8, 0.3):
        scene.step([(x, 10.0, 10.0), (x + 0.35, 10.2, 10.0)], velocities=[(0, 0, 0), (-0.01, 0.0, 0.0)])
        forces.append(scene.body_forces())
    np.testing.assert_allclose(forces[1], forces[0], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(forces[2], forces[0], rtol=1e-5, atol=1e-7)
    assert forces[0][0, 0] < 0.0


# ---------------------------------------------------------------------------------------------
# Dense random markers: momentum balance and pair search


def random_markers(rng, count, radius):
    """`count` random points in a ball of `radius` with random unit normals."""
    points = rng.normal(size=(count, 3))
    points *= radius * rng.random((count, 1)) ** (1 / 3) / np.linalg.norm(points, axis=1, keepdims=True)
    normals = rng.normal(size=(count, 3))
    return points, normals / np.linalg.norm(normals, axis=1, keepdims=True)


def random_obstacle(rng, device, count, centre, radius):
    points, normals = random_markers(rng, count, radius)
    points += centre
    arrays = [
        wp.array(a.astype(np.float32), dtype=wp.vec3, device=device)
        for a in (points - RETRACTION * normals, normals, 0.02 * rng.normal(size=(count, 3)))
    ]
    capsule = (tuple(centre), tuple(centre), radius + 1e-3)
    return Obstacle(*arrays, centre=tuple(centre), capsules=[capsule], retraction=RETRACTION)


def test_dense_random_contacts_conserve_momentum(device):
    """Six bodies of random markers (random normals, poses, velocities) and an obstacle crowded
    together: all contact forces sum to zero and all torques about the origin cancel, to
    round-off (1e-6 of the largest load); range sums match marker sums; a second evaluation
    gives the same loads bit for bit."""
    rng = np.random.default_rng(7)
    templates = [template_from(*random_markers(rng, 150, 2.0)) for _ in range(6)]
    obstacle = random_obstacle(rng, device, 200, np.array([15.0, 15.0, 15.0]), 2.0)
    scene = Bodies(templates, (30, 30, 30), device=device, obstacle=obstacle)
    positions = 15.0 + rng.uniform(-2.5, 2.5, size=(6, 3))
    quats = rng.normal(size=(6, 4))
    motion = (
        positions,
        quats / np.linalg.norm(quats, axis=1, keepdims=True),
        0.02 * rng.normal(size=(6, 3)),
        0.01 * rng.normal(size=(6, 3)),
    )
    scene.step(*motion)
    c = scene.contacts
    f, fo = c.marker_loads()[0], c.marker_loads(obstacle=True)[0]
    scene.step(*motion)  # fixed-point sums: the same loads whatever order the pairs come in
    np.testing.assert_array_equal(c.marker_loads()[0], f)
    np.testing.assert_array_equal(c.marker_loads(obstacle=True)[0], fo)
    scale = np.abs(f).max()
    assert c.diagnostics().active_pairs > 200 and np.abs(fo).max() > 0.0
    np.testing.assert_allclose(f.sum(axis=0) + fo.sum(axis=0), 0.0, atol=1e-6 * scale * len(f))
    np.testing.assert_allclose(scene.torque_about_origin(), 0.0, atol=1e-6 * 20.0 * scale * len(f))
    per_body = np.add.reduceat(f, c.segment_start.numpy()[:-1])
    np.testing.assert_allclose(c.segment_force.numpy(), per_body, rtol=1e-5, atol=1e-6 * scale)
    np.testing.assert_allclose(c.obstacle_total_force.numpy()[0], fo.sum(axis=0), rtol=1e-5, atol=1e-6 * scale)


def brute_force_pairs(points, body, obstacle_points, size, periodic):
    """Pairs within REACH (nearest image): {(i, j) i < j} between bodies and {(i, -1 - k)} with
    the obstacle, and the pairs within 1e-4 of REACH (float32 may round them either way)."""
    size, wrap = np.asarray(size, np.float64), np.asarray(periodic)

    def within(a, b):
        d = b[None, :, :] - a[:, None, :]
        d -= wrap * size * np.round(d / size)
        r = np.linalg.norm(d, axis=-1)
        return r < REACH, np.abs(r - REACH) < 1e-4

    near, edge = within(points, points)
    other = body[:, None] != body[None, :]
    upper = np.triu(np.ones_like(near), 1)
    pairs = {(i, j) for i, j in zip(*np.nonzero(near & other & upper))}
    unsure = {(i, j) for i, j in zip(*np.nonzero(edge & other & upper))}
    near, edge = within(points, obstacle_points)
    pairs |= {(i, -1 - k) for i, k in zip(*np.nonzero(near))}
    unsure |= {(i, -1 - k) for i, k in zip(*np.nonzero(edge))}
    return pairs, unsure


def test_hash_grid_pairs_equal_brute_force(device):
    """Random markers spread over and slightly beyond a box periodic in x and y (walls in z),
    plus markers on and just across its faces: the hash grid finds exactly the pairs that an
    O(N^2) nearest-image search finds (pairs within 1e-4 of the reach excepted)."""
    rng = np.random.default_rng(11)
    size, periodic = (11.0, 9.0, 10.0), (True, True, False)
    lo, hi = -1.5, np.array(size) + 1.5
    bodies = [rng.uniform(lo, hi, size=(400, 3)) for _ in range(5)]
    edges = np.array(
        [
            [0.0, 4.0, 5.0],
            [11.0, 4.3, 5.0],
            [0.2, 0.0, 3.0],
            [10.9, 9.0, 3.1],
            [-0.4, 8.8, 0.0],
            [11.3, -0.3, 10.0],
            [5.0, 0.05, -0.5],
            [5.2, 8.9, 10.4],
            [0.0, 0.0, 0.0],
            [11.0, 9.0, 0.6],
        ]
    )
    bodies[0] = np.concatenate([bodies[0], edges[::2]])
    bodies[1] = np.concatenate([bodies[1], edges[1::2]])
    normals = [rng.normal(size=p.shape) for p in bodies]
    templates = [template_from(p, n / np.linalg.norm(n, axis=1, keepdims=True), 0.0) for p, n in zip(bodies, normals)]
    obstacle_points = rng.uniform(lo, hi, size=(300, 3)).astype(np.float32)
    arrays = [wp.array(a, dtype=wp.vec3, device=device) for a in (obstacle_points, np.zeros_like(obstacle_points))]
    obstacle = Obstacle(
        arrays[0],
        arrays[1],
        arrays[1],
        centre=(0.0, 0.0, 0.0),
        capsules=[((5.0, 4.0, 5.0), (5.0, 4.0, 5.0), 20.0)],
        retraction=0.0,
    )
    markers = MarkerSet([(t, b) for b, t in enumerate(templates)], device)
    contacts = Contacts(markers, size, periodic, 0.0, obstacle=obstacle)
    zeros = wp.zeros(5, dtype=wp.vec3, device=device)
    quats = wp.array(np.tile(IDENTITY, (5, 1)).astype(np.float32), dtype=wp.quat, device=device)
    at_rest = pose(zeros, quats, zeros, zeros)
    markers.place(at_rest)  # world positions = template positions, exactly
    contacts.compute(at_rest)
    contacts.diagnostics()  # a dense cloud overflows the initial list: the read grows it, the next step searches
    contacts.compute(at_rest)
    found = contacts.pair_list()
    found = {(int(i), int(j)) if j < 0 else (int(min(i, j)), int(max(i, j))) for i, j in found}
    expected, unsure = brute_force_pairs(
        markers.position.numpy().astype(np.float64),
        markers.body.numpy(),
        obstacle_points.astype(np.float64),
        size,
        periodic,
    )
    assert contacts.n_pairs == len(found)  # no pair recorded twice
    assert len(expected) > 1000 and any(j < 0 for _, j in expected)
    assert found - unsure == expected - unsure
    assert (400, 805) in found and (400, 805) in expected  # x = 0 and x = 11, 0.3 apart in y across the face


def test_pair_list_overflow_keeps_every_pair_then_grows(device):
    """A list too short gives the loads of an ample one in the same step, bit for bit (the points
    whose runs do not fit find their partners in the grid); the next host read grows it to fit
    and the next step fills it; past max_capacity the read raises ContactOverflowError. No pair
    is ever dropped."""
    positions = [(10.0, 10.0, 10.0), (10.3, 10.1, 10.0)]
    ample = Bodies([patch(+1.0), patch(-1.0)], (20, 20, 20), device=device)
    ample.step(positions)
    small = Bodies([patch(+1.0), patch(-1.0)], (20, 20, 20), device=device, capacity=8)
    small.step(positions)
    np.testing.assert_array_equal(small.contacts.marker_loads()[0], ample.contacts.marker_loads()[0])
    small.contacts.diagnostics()
    assert (
        small.contacts.capacity >= 2 * small.contacts.n_pairs and small.contacts.n_pairs == ample.contacts.n_pairs > 8
    )
    small.step(positions)
    assert len(small.contacts.pair_list()) == ample.contacts.n_pairs  # every run in the list now
    np.testing.assert_array_equal(small.contacts.marker_loads()[0], ample.contacts.marker_loads()[0])
    capped = Bodies([patch(+1.0), patch(-1.0)], (20, 20, 20), device=device, capacity=8, max_capacity=16)
    capped.step(positions)
    np.testing.assert_array_equal(capped.contacts.marker_loads()[0], ample.contacts.marker_loads()[0])
    with pytest.raises(ContactOverflowError, match="max_capacity = 16"):
        capped.contacts.diagnostics()


# ---------------------------------------------------------------------------------------------
# Pre-check and capsules


def test_an_obstacle_near_many_bodies_lists_them_all(device):
    """A plate obstacle (z = 10) under 41 spheres (d = 2, 0.3 cells above it) and a 42nd (d = 4)
    sunk to its centre: more neighbours than a body lists (MAX_NEIGHBOURS = 32). The plate lists
    only its points near a sphere, and the backstop pushes exactly its points deeper than the
    reach inside the last sphere (rho < 0.88 on a 0.5 grid about it: 12) out of it."""
    g = (np.arange(60) - 29.5) * 0.5
    y, x = np.meshgrid(g, g, indexing="ij")
    plate = np.column_stack([x.ravel() + 20.0, y.ravel() + 20.0, np.full(x.size, 10.0)])  # true surface
    up = np.tile([0.0, 0.0, 1.0], (len(plate), 1))
    arrays = [
        wp.array(a.astype(np.float32), dtype=wp.vec3, device=device)
        for a in (plate - RETRACTION * up, up, np.zeros_like(up))
    ]
    capsule = ((5.0, 20.0, 10.0), (35.0, 20.0, 10.0), 15.0 * math.sqrt(2.0))
    obstacle = Obstacle(*arrays, centre=(20.0, 20.0, 10.0), capsules=[capsule], retraction=RETRACTION)
    small, large = retracted(sphere_template(2.0)), retracted(sphere_template(4.0))
    scene = Bodies([small] * 41 + [large], (40, 40, 20), device=device, obstacle=obstacle)
    grid = [(8.25 + 3.0 * i, 8.25 + 3.0 * j, 11.3) for i in range(7) for j in range(6)][:41]
    sunk = (33.0, 33.0, 10.0)  # amid four plate points, clear of the small spheres
    scene.step(grid + [sunk])
    c = scene.contacts
    assert c.neighbours.count.numpy()[c.n_bodies] == 42
    listed = int((c.active.numpy()[c.n_markers :] != 0).sum())
    deep = int((2.0 - np.linalg.norm(plate - sunk, axis=1) > REACH).sum())
    backstops = c.diagnostics().backstops
    print(f"plate points listed {listed} of {len(plate)}; backstops {backstops} (deep points {deep})")
    assert deep == 12 and backstops == deep
    assert listed < 0.5 * len(plate)


def test_far_bodies_list_nothing_and_loads_clear(device):
    """Bodies far from each other and from walls: no point listed, no pairs, zero loads; after a
    contact the loads go back to zero once the bodies part; a body near a wall alone lists its
    points near the wall and no pairs."""
    cyl = retracted(cylinder_template(4.0, 6.0, spacing=0.5))
    scene = Bodies([cyl, cyl], (30, 20, 20), device=device)
    c = scene.contacts

    def listed():
        return int(c.search.listed.numpy()[0])

    apart = [(8.0, 10.0, 10.0), (22.0, 10.0, 10.0)]
    assert not scene.step(apart)
    assert listed() == 0 and c.n_pairs == 0 and np.all(c.marker_loads()[0] == 0.0)
    assert scene.step([(12.0, 10.0, 10.0), (12.0, 10.0, 14.2)])
    assert listed() > 0 and c.n_pairs > 0 and np.abs(scene.body_forces()).max() > 0.0
    assert not scene.step(apart)
    assert listed() == 0
    for array in (*c.marker_loads(), c.segment_force.numpy()):
        assert np.all(array == 0.0)
    assert scene.step([(8.0, 10.0, 2.2), (22.0, 10.0, 10.0)])  # body 0 touches the z- wall
    assert 0 < listed() < c.markers.templates[0].count and c.n_pairs == 0
    assert scene.body_forces()[0, 2] > 0.0 and np.all(scene.body_forces()[1] == 0.0)


def test_precheck_looks_past_the_nearest_image_of_centres(device):
    """In a 16-cell periodic box a 14-cell rod (centre x = 7) and a sphere at x = 15.2 touch
    directly, though the nearest image of the sphere's centre lies at x = -0.8, far from the rod."""
    direction = np.array([14.0, 2.0, 0.0]) / math.hypot(14.0, 2.0)
    rod = retracted(cylinder_template(1.0, math.hypot(14.0, 2.0), spacing=0.25))
    ball = retracted(sphere_template(1.0, spacing=0.25))
    scene = Bodies([rod, ball], (16, 12, 12), periodic=(True, True, True), device=device)
    to_rod = np.append(np.cross([1.0, 0.0, 0.0], direction), 1.0 + direction[0])  # body x onto the rod axis
    assert scene.step([(7.0, 1.0, 6.0), (15.2, 2.5, 6.0)], quats=[to_rod / np.linalg.norm(to_rod), IDENTITY])
    assert scene.contacts.n_pairs > 0 and scene.contacts.diagnostics().active_pairs > 0


@pytest.mark.parametrize(
    "template",
    [cylinder_template(4.0, 10.0, spacing=0.5), sphere_template(6.0, spacing=0.5)],
    ids=["cylinder", "sphere"],
)
def test_template_capsules_are_tight_around_the_true_surface_points(template):
    """Every true-surface point lies within the capsule (1e-9) and some touch its boundary (1e-6);
    the radius is d/2 (rel. 1e-5), a sphere's axis segment nearly a point."""
    inside = retracted(template)
    half, radius = template_capsule(inside, RETRACTION)
    p = inside.positions.astype(np.float64) + RETRACTION * inside.normals
    along = np.clip(p[:, 0], -half, half)
    distance = np.linalg.norm(p - np.column_stack([along, np.zeros((len(p), 2))]), axis=1)
    assert distance.max() <= radius + 1e-9 and distance.max() == pytest.approx(radius, abs=1e-6)
    assert radius == pytest.approx(0.5 * template.diameter, rel=1e-5)
    if template.shape == "sphere":
        assert half < 1e-2  # float32 points scatter ~1e-6 about the sphere: a tiny segment
    else:
        assert 0.4 * template.length < half < 0.5 * template.length  # up to the last ring of side markers


def test_capsule_margin_flags_deformed_bodies(device):
    """A margin widens the pre-check: cylinders 1.5 cells beyond reach are flagged with a margin of 1."""
    cyl = retracted(cylinder_template(4.0, 6.0, spacing=0.5))
    scene = Bodies([cyl, cyl], (20, 20, 20), device=device)
    far = [(10.0, 10.0, 6.0), (10.0, 10.0, 10.0 + REACH + 1.5)]
    assert not scene.step(far)
    scene.contacts.set_capsule_margin(1.0)
    assert scene.step(far) and scene.contacts.n_pairs == 0
    with pytest.raises(ValueError, match="capsule_margin"):
        scene.contacts.set_capsule_margin(-1.0)


# ---------------------------------------------------------------------------------------------
# Moving bodies


def about_y(angle):
    return (0.0, math.sin(0.5 * angle), 0.0, math.cos(0.5 * angle))


BODY_X_UP = about_y(-0.5 * math.pi)  # turns body x onto world z


def true_surface(markers, body) -> np.ndarray:
    """World true-surface points of one body's markers where they are now (float64)."""
    first, count = int(markers.offsets.numpy()[body]), markers.templates[body].count
    points = (
        markers.position.numpy()[first : first + count] + RETRACTION * markers.normal.numpy()[first : first + count]
    )
    return points.astype(np.float64)


class Dynamics:
    """Bodies moved by their contact loads and a constant drive (n, 3) alone, no fluid, as a
    simulation step moves them: markers placed, contacts computed (the device decides whether
    to search), then the sub-steps of coupling.advance_in_contact."""

    def __init__(self, templates, bodies: RigidBodies, size, drive, device, **options):
        self.markers = MarkerSet([(t, b) for b, t in enumerate(templates)], device)
        self.bodies = bodies
        self.contacts = Contacts(self.markers, size, (False, False, False), RETRACTION, **options)
        n = len(templates)
        self.load = body_loads(
            wp.array(np.asarray(drive, np.float64), dtype=wp.vec3d, device=device),
            wp.zeros(n, dtype=wp.vec3d, device=device),
        )
        self.total = body_loads(*(wp.zeros(n, dtype=wp.vec3d, device=device) for _ in range(2)))
        self.segments = segment_ranges(np.ones(n), device)  # the contacts' one range a body
        self.searches = 0

    def place(self, flags=None):
        b = self.bodies
        self.markers.place(b.pose, bodies=flags)

    def step(self):
        b = self.bodies
        self.place()
        self.contacts.compute(b.pose)
        self.searches += int(self.contacts.search.flag.numpy()[0])
        advance_in_contact(b, self.contacts, self.load, self.total, self.segments, self.place)
        self.place()


IMPACT_GAP = 2.5  # the cylinder's lowest point above the plate at the start


def impact(device, tilt, speed, striker, d=6.0, length=12.0, gamma=1.25):
    """A free cylinder (diameter d, length, density gamma), its axis tilted from the vertical,
    and a flat square plate of markers at z = 6 closing in at `speed`: striker "cylinder": the
    cylinder falls onto a fixed plate body, pushed down by a constant force (2e-3 g its mass);
    "plate": an obstacle plate moving up at `speed` strikes the cylinder at rest. Returns the
    smallest distance of the cylinder's true-surface points above the plate's plane, step by
    step, and the dynamics. (tools/contact_impacts.py runs it for other cylinders.)"""
    axis = np.array([math.sin(tilt), 0.0, math.cos(tilt)])
    low = 0.5 * length * axis[2] + 0.5 * d * axis[0]  # of the lowest rim point below the centre
    quat = about_y(-0.5 * math.pi + tilt)
    mass = gamma * math.pi * d * d / 4.0 * length
    cylinder = retracted(cylinder_template(d, length, 0.5))
    width = max(4.0 * d, length + 2.0 * d)
    half, middle, plate_z = 0.5 * width - 4.0, 0.5 * width, 6.0
    plate, centre, size = (
        patch(+1.0, n=int(4 * half) + 1),
        (middle, middle, plate_z + IMPACT_GAP + low),
        (width, width, 8.0 * d),
    )
    if striker == "cylinder":
        bodies = RigidBodies(
            [centre, (middle, middle, plate_z)],
            [quat, BODY_X_UP],
            [mass, 1.0],
            [cylinder_inertia(mass, d, length), (1.0, 1.0, 1.0)],
            velocity=[(0, 0, -speed), (0, 0, 0)],
            motion=["free", "fixed"],
            device=device,
        )
        scene = Dynamics(
            [cylinder, plate], bodies, size, [(0.0, 0.0, -2e-3 * mass), (0.0, 0.0, 0.0)], device, speed=speed
        )
        moved = 0.0
    else:
        turn = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # BODY_X_UP as a matrix
        points = plate.positions.astype(np.float64) @ turn.T + (middle, middle, plate_z)
        arrays = [
            wp.array(a.astype(np.float32), dtype=wp.vec3, device=device)
            for a in (points, plate.normals @ turn.T, np.tile([0.0, 0.0, speed], (len(points), 1)))
        ]
        capsule = ((middle - half, middle, plate_z), (middle + half, middle, plate_z), half + 0.01)
        obstacle = Obstacle(*arrays, centre=(middle, middle, plate_z), capsules=[capsule], retraction=RETRACTION)
        bodies = RigidBodies([centre], [quat], [mass], [cylinder_inertia(mass, d, length)], device=device)
        scene = Dynamics(
            [cylinder], bodies, size, [(0.0, 0.0, 0.0)], device, speed=speed, obstacle=obstacle, obstacle_speed=speed
        )
        moved = speed
    distances = []
    for step in range(int((IMPACT_GAP + 1.0) / speed) + 30):
        if moved:  # the obstacle's owner moves it before each step's contacts
            arrays[0].assign((points + (0.0, 0.0, moved * step)).astype(np.float32))
        scene.step()
        plane = plate_z + moved * (step + 1)
        distances.append(true_surface(scene.markers, 0)[:, 2].min() - plane)
    return np.array(distances), scene


@pytest.mark.parametrize("striker", ["cylinder", "plate"])
@pytest.mark.parametrize("tilt", [0.0, 0.25 * math.pi], ids=["end-on", "rim-first"])
@pytest.mark.parametrize("speed", [0.05, 0.1, 0.2, MAX_CLOSING_SPEED])
def test_impacts_never_pass_into_a_plate(device, speed, tilt, striker):
    """End-on and rim-first impacts of a cylinder (d = 6, l = 12, gamma = 1.25) and a plate at up
    to MAX_CLOSING_SPEED: the cylinder's true-surface points stay above the plate at every step
    (without contacts the cylinder would cross the plate's plane within the run)."""
    distances, scene = impact(device, tilt, speed, striker)
    print(f"smallest distance {distances.min():.3f}, searches {scene.searches} in {len(distances)} steps")
    assert distances[0] > 1.0 and distances.min() > 0.0


@pytest.mark.parametrize("deforming", [False, True], ids=["rigid", "deforming"])
def test_adaptive_search_lists_every_pair_within_reach(device, deforming):
    """Three spinning cylinders on crossing paths and an obstacle moving at its bound speed, in a
    box periodic in x and y: at every quarter step the pairs of the last search hold every pair
    within the force reach that a brute-force search of the present points finds, while the
    search runs on fewer than half the steps. deforming: the schedule that tracks each point."""
    rng = np.random.default_rng(5)
    size, periodic = (20.0, 20.0, 16.0), (True, True, False)
    cylinder = retracted(cylinder_template(3.0, 6.0, 0.5))
    speed, obstacle_speed = 0.12, 0.08  # the bounds given to Contacts: markers move at up to 0.1
    centres = [(6.5, 10.0, 8.0), (13.5, 13.2, 8.5), (10.0, 6.2, 7.5)]
    velocity = [(0.05, 0.0, 0.0), (-0.05, 0.0, 0.0), (0.0, 0.04, 0.01)]
    omega = [(0.0, 0.0, 0.01), (0.01, 0.0, 0.0), (0.0, 0.008, 0.0)]
    quats = [IDENTITY, (0.0, 0.0, math.sin(math.pi / 8), math.cos(math.pi / 8)), BODY_X_UP]
    bodies = RigidBodies(
        centres, quats, 1.0, (1.0, 1.0, 1.0), velocity=velocity, omega=omega, motion="prescribed", device=device
    )
    points, normals = random_markers(rng, 150, 1.5)
    points += (10.0, 10.0, 12.5)
    obstacle_velocity = np.array([0.0, 0.0, -obstacle_speed])
    arrays = [
        wp.array(a.astype(np.float32), dtype=wp.vec3, device=device)
        for a in (points - RETRACTION * normals, normals, np.tile(obstacle_velocity, (150, 1)))
    ]
    markers = MarkerSet([(cylinder, b) for b in range(3)], device)
    contacts = Contacts(
        markers,
        size,
        periodic,
        RETRACTION,
        speed=speed,
        obstacle_speed=obstacle_speed,
        deforming=deforming,
        capacity=200_000,  # prescribed bodies pass into each other
        obstacle=Obstacle(
            *arrays,
            centre=(10.0, 10.0, 8.0),
            retraction=RETRACTION,
            capsules=[((10.0, 10.0, 4.0), (10.0, 10.0, 15.0), 2.0)],
        ),
    )

    def place():
        markers.place(bodies.pose)

    first = markers.offsets.numpy()
    steps, searches, checked = 40, 0, 0
    for step in range(steps):
        arrays[0].assign((points - RETRACTION * normals + obstacle_velocity * step).astype(np.float32))
        place()
        contacts.compute(bodies.pose)
        searches += int(contacts.search.flag.numpy()[0])
        found = {(int(i), int(j)) for i, j in contacts.pair_list()}
        for quarter in range(4):
            surface = [true_surface(markers, b) for b in range(3)] + [points + obstacle_velocity * step]
            for a in range(3):
                for b in range(a + 1, 4):
                    near, edge = pairs_within(surface[a], surface[b], size, periodic)
                    i, j = np.nonzero(near & ~edge)
                    j = first[b] + j if b < 3 else -1 - j
                    missing = set(zip((first[a] + i).tolist(), j.tolist())) - found
                    assert not missing, (step, quarter, sorted(missing)[:5])
                    checked += len(i)
            bodies.advance(np.zeros((3, 3)), np.zeros((3, 3)), 0.25)
            place()
    print(f"{searches} searches in {steps} steps; {checked} pairs within reach checked")
    assert checked > 2000 and searches <= steps // 2


def pairs_within(a, b, size, periodic):
    """(len(a), len(b)) masks: points within REACH (nearest image), and within 1e-4 of it (float32
    may round those either way); nothing where the bounding boxes are farther apart."""
    size, wrap = np.asarray(size), np.asarray(periodic)
    centres = 0.5 * (b.max(0) + b.min(0)) - 0.5 * (a.max(0) + a.min(0))
    centres -= wrap * size * np.round(centres / size)
    apart = np.abs(centres) - 0.5 * (a.max(0) - a.min(0) + b.max(0) - b.min(0))
    if np.any(apart > REACH):
        none = np.zeros((len(a), len(b)), bool)
        return none, none
    d = b[None, :, :] - a[:, None, :]
    d -= wrap * size * np.round(d / size)
    r = np.linalg.norm(d, axis=-1)
    return r < REACH, np.abs(r - REACH) < 1e-4


def test_deep_overlap_is_pushed_apart(device):
    """Crossed cylinders (d = 4) overlapping by 1, 1.5 and 2 cells: past the force reach (1.118)
    the backstop joins Table 2 (only there); the loads push the bodies apart, harder the deeper,
    balance, and their torques about the origin cancel."""
    cyl = retracted(cylinder_template(4.0, 10.0, spacing=0.5))
    turn = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    pushes = []
    for depth in (1.0, 1.5, 2.0):
        scene = Bodies([cyl, cyl], (24, 24, 24), device=device)
        scene.step([(12.0, 12.0, 10.0), (12.0, 12.0, 14.0 - depth)], quats=[IDENTITY, turn])
        f, backstops = scene.body_forces(), scene.contacts.diagnostics().backstops
        assert (backstops > 0) == (depth > REACH), depth
        scale = 1e-6 * np.abs(f).max()
        np.testing.assert_allclose(f[0] + f[1], 0.0, atol=scale)
        torque = scene.contacts.segment_torque.numpy() + np.cross(scene.pos.numpy(), f)  # reactions: in the range sums
        np.testing.assert_allclose(torque.sum(axis=0), 0.0, atol=50.0 * scale)
        assert f[1, 2] > 0.0 and abs(f[1, 0]) < 1e-3 * f[1, 2] and abs(f[1, 1]) < 1e-3 * f[1, 2]
        pushes.append(f[1, 2])
    assert np.all(np.diff(pushes) > 0.0)


def test_a_heavy_cylinder_past_the_force_reach_is_pushed_back(device):
    """A heavy cylinder (d = 6, l = 12, gamma = 300) falls at 0.25 cells a step onto a fixed one
    crossed under it: Table 2 does not stop it within its reach (the overlap passes 1.118 cells,
    where marker pairs fall silent); the backstop stops it short of the lower one's middle and
    pushes it back out (without the backstop it sinks 4.3 cells deep and is still 2.1 cells into
    the lower cylinder after 80 steps)."""
    d, length = 6.0, 12.0
    cyl = retracted(cylinder_template(d, length, 0.5))
    turn = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    mass = 300.0 * math.pi * d * d / 4.0 * length
    bodies = RigidBodies(
        [(12.0, 12.0, 10.0), (12.0, 12.0, 10.0 + d + 2.5)],
        [IDENTITY, turn],
        mass,
        cylinder_inertia(mass, d, length),
        velocity=[(0, 0, 0), (0, 0, -0.25)],
        motion=["fixed", "free"],
        device=device,
    )
    scene = Dynamics([cyl, cyl], bodies, (24.0, 24.0, 28.0), np.zeros((2, 3)), device, speed=0.25)
    separation, backstops = [], 0
    for _ in range(80):
        scene.step()
        separation.append(true_surface(scene.markers, 1)[:, 2].min() - true_surface(scene.markers, 0)[:, 2].max())
        backstops = max(backstops, scene.contacts.diagnostics().backstops)
    print(f"deepest overlap {-min(separation):.3f}, backstops {backstops}, apart by {separation[-1]:.3f}")
    assert REACH < -min(separation) < 0.5 * d and backstops > 0
    assert separation[-1] > 0.0 and bodies.velocity[1, 2] > 0.0


TOUCHING = """
[domain]
size = [20, 16, 14]
[fluid]
tau = 0.8
[gravity]
g = [0.0, 0.0, -0.002]
[particles]
shape = "cylinder"
diameter = 4
aspect = 2
gamma = 1.5
[[particles.list]]
position = [10.0, 5.5, 2.6]
axis = [1.0, 0.0, 0.0]
[[particles.list]]
position = [10.0, 10.1, 2.6]
axis = [1.0, 0.0, 0.0]
[run]
steps = 10
"""


def test_contact_stage_reads_nothing_back(device, monkeypatch):
    """Ten steps of two cylinders lying side by side 0.6 apart on the floor: the contact stage
    (the search, the forces, the sub-steps) makes no wp.array.numpy or wp.copy call, while the
    pair and wall contacts act (read afterwards)."""
    sim = Simulation(Scene.from_text(TOUCHING), device)
    sim.advance(1)  # compile and warm up outside the count
    calls = []

    def counted(original):
        def call(*args, **kwargs):
            frame = sys._getframe(1)
            while frame is not None:
                if frame.f_code.co_filename.endswith("contacts.py") or frame.f_code.co_name == "advance_in_contact":
                    calls.append(original.__name__)
                    break
                frame = frame.f_back
            return original(*args, **kwargs)

        return call

    monkeypatch.setattr(wp.array, "numpy", counted(wp.array.numpy))
    monkeypatch.setattr(wp, "copy", counted(wp.copy))
    sim.advance(10)
    monkeypatch.undo()
    diagnostics = sim.contacts.diagnostics()
    assert calls == []
    assert diagnostics.active_pairs > 0 and diagnostics.wall_contacts > 0


# ---------------------------------------------------------------------------------------------
# [contacts] scene keys

SCENE = """
[domain]
size = [12, 12, 12]
[fluid]
tau = 0.8
[run]
steps = 1
"""


def test_contacts_section_defaults_to_table2():
    assert Scene.from_text(SCENE).contacts == ContactSettings(True, 5.0, 0.5, 0.5, 5.0, 1.0, 0.2, 0.5)
    given = Scene.from_text(SCENE + "[contacts]\nenabled = false\nk = 2.0\ndelta_d = 1.5\nkt = 0.0\n").contacts
    assert (given.enabled, given.k, given.delta_d, given.kt, given.delta0) == (False, 2.0, 1.5, 0.0, 0.5)


@pytest.mark.parametrize(
    "text, fragments",
    [
        ("k = -1.0", ["contacts.k = -1", "> 0"]),
        ("lam = 0", ["contacts.lam = 0"]),
        ("kn = -0.5", ["contacts.kn = -0.5", ">= 0"]),
        ("delta_sat = 1.0", ["contacts.delta_sat = 1", "< contacts.delta_d = 1"]),
        ("delta_d = 0.4", ["contacts.delta_d = 0.4", ">= contacts.delta0 = 0.5"]),
        ("delta0 = 1.5", ["contacts.delta0 = 1.5", "<= contacts.delta_d = 1"]),
        ("delta_d = 0.15\ndelta0 = 0.1", ["contacts.delta_d = 0.15", "> contacts.delta_sat = 0.2"]),
        ("enabled = 1", ["contacts.enabled = 1", "true or false"]),
        ('kt = "big"', ['contacts.kt = "big"']),
        ("stiffness = 3.0", ["unknown key contacts.stiffness"]),
    ],
)
def test_bad_contacts_key_is_named(text, fragments):
    with pytest.raises(SceneError) as err:
        Scene.from_text(SCENE + "[contacts]\n" + text + "\n")
    for fragment in fragments:
        assert fragment in str(err.value)


def test_check_warns_of_closing_speeds_beyond_the_tested_ones():
    """The bed (fastest motion 0.042 cells a step) gets no contact-speed warning; with four times
    its gravity (closing at 0.33, above MAX_CLOSING_SPEED) it gets one that names both speeds."""
    text = (Path(__file__).resolve().parents[1] / "scenes" / "bed_d6.toml").read_text()
    assert not [w for w in Scene.from_text(text).warnings() if "close in" in w]
    fast = Scene.from_text(text.replace("g = [0.0, 0.0, -0.002]", "g = [0.0, 0.0, -0.008]"))
    (note,) = [w for w in fast.warnings() if "close in" in w]
    assert "0.333 cells a step" in note and f"{MAX_CLOSING_SPEED:g}" in note
