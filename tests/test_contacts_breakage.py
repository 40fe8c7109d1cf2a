"""Marker contacts on bodies that break (bodies as segment ranges): a fiber split by hand into
two slots and `Contacts.follow` gives the loads and pairs of the same markers built as two
bodies; empty body slots are never near anything; a resume's `every` rebuilds the outlines."""

import dataclasses
import math

import numpy as np
import pytest
import warp as wp

from warpfib.bodies import pose, segment_ranges
from warpfib.contacts import Contacts, template_capsule
from warpfib.kernels.bodies import Cuts
from warpfib.markers import MarkerSet, MarkerTemplate, cylinder_template

RETRACTION = 0.3
D, L, N = 4.0, 16.0, 8  # the fiber: diameter, length, segments
SLOTS = 8
CHILD = 2  # the first empty slot: the fiber's segments 4..7 go there
SIZE = (40.0, 24.0, 24.0)  # walls on every face
FIBER = np.array([20.0, 12.0, 2.6])  # along x, 0.6 above the floor
STRIKER = np.array([25.0, 12.0, 5.1])  # a short cylinder across segment 6, 1.5 cells into it
ACROSS = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))  # body x onto world y
IDENTITY = (0.0, 0.0, 0.0, 1.0)
TOLERANCE = 1e-5  # relative to the largest load
SPEED = 0.05  # the markers' speed bound: a skin of 0.2


def retracted(template):
    return dataclasses.replace(template, positions=template.positions - RETRACTION * template.normals)


def half_of(template, lower: bool) -> MarkerTemplate:
    """The fiber's markers of segments 0..3 (lower) or 4..7 as a 4-segment body about its own centre."""
    keep = (template.segment < N // 2) if lower else (template.segment >= N // 2)
    shift = np.array([0.25 * L if lower else -0.25 * L, 0.0, 0.0], np.float32)
    return MarkerTemplate(
        template.positions[keep] + shift,
        template.normals[keep],
        template.areas[keep],
        template.segment[keep] - (0 if lower else N // 2),
        N // 2,
        0.5 * template.volume,
        "cylinder",
        D,
        0.5 * L,
    )


def upload_pose(positions, quats, velocities, device):
    n = len(positions)

    def array(values, dtype):
        return wp.array(np.asarray(values, np.float32), dtype=dtype, device=device)

    return pose(
        array(positions, wp.vec3), array(quats, wp.quat), array(velocities, wp.vec3), array(np.zeros((n, 3)), wp.vec3)
    )


def loads(contacts) -> tuple:
    return tuple(a.numpy().astype(np.float64) for a in (contacts.segment_force, contacts.segment_torque))


def segment_start(markers) -> np.ndarray:
    """One range a segment row (the markers are ordered by body, then segment)."""
    rows = np.concatenate([markers.first_segment.numpy()[b] + t.segment for b, t in markers.templates.items()])
    return np.searchsorted(rows, np.arange(markers.n_segment_rows + 1))


def cuts(child, device, every=0) -> Cuts:
    c = Cuts()
    c.child = wp.array(np.asarray(child, np.int32), dtype=wp.int32, device=device)
    c.every = every
    return c


class Split:
    """The fiber (slot 0) and the striker (slot 1) in a set of SLOTS slots, the fiber placed whole
    moving, then split by hand: segments 4..7 to slot CHILD, as a break does."""

    def __init__(self, device):
        self.device = device
        self.fiber = retracted(cylinder_template(D, L, 0.5, n_segments=N))
        assert np.all(np.diff(self.fiber.segment) >= 0)  # ordered by segment: one range a row
        self.striker = retracted(cylinder_template(D, 0.5 * L, 0.5))
        self.markers = MarkerSet([(self.fiber, 0), (self.striker, 1)], device, capacity=SLOTS)
        self.segments = segment_ranges(self.markers.segment_counts[:2], device, capacity=SLOTS)
        positions = np.tile([5.0, 5.0, 5.0], (SLOTS, 1))  # empty slots: anywhere
        positions[0], positions[1] = FIBER, STRIKER
        quats = np.tile(IDENTITY, (SLOTS, 1))
        quats[1] = ACROSS
        velocities = np.zeros((SLOTS, 3))
        velocities[0], velocities[1] = (0.01, 0.0, -0.02), (0.0, 0.005, -0.03)  # lubrication acts too
        self.markers.place(upload_pose(positions, quats, velocities, device))
        self.contacts = Contacts(
            self.markers,
            SIZE,
            (False, False, False),
            RETRACTION,
            segment_start=segment_start(self.markers),
            segments=self.segments,
            speed=SPEED,
        )
        # the break: slot 0 keeps segments 0..3, slot CHILD takes 4..7 and their markers
        first, count, body = (a.numpy() for a in (self.segments.first, self.segments.count, self.segments.body))
        first[CHILD], count[0], count[CHILD] = N // 2, N // 2, N // 2
        body[N // 2 : N] = CHILD
        for array, values in ((self.segments.first, first), (self.segments.count, count), (self.segments.body, body)):
            array.assign(values)
        held = self.markers.body.numpy()
        held[np.flatnonzero(self.fiber.segment >= N // 2)] = CHILD  # the fiber's markers come first
        self.markers.body.assign(held)
        positions[0], positions[CHILD] = FIBER - (0.25 * L, 0, 0), FIBER + (0.25 * L, 0, 0)  # the fragments' centres
        velocities[CHILD] = velocities[0]
        self.pose = upload_pose(positions, quats, velocities, device)
        self.rows = (0, CHILD, 1)  # the reference's bodies 0, 1, 2 are these slots


def reference(split: Split):
    """The split's world markers built as three bodies: the fiber's halves, both of fiber 0 (no
    contact between them, as between the fragments of a break), and the striker."""
    d = split.device
    templates = [half_of(split.fiber, True), half_of(split.fiber, False), split.striker]
    markers = MarkerSet([(t, b) for b, t in enumerate(templates)], d)
    for name in ("position", "normal", "velocity"):
        wp.copy(getattr(markers, name), getattr(split.markers, name))
    home = markers.home.numpy()
    home[home == 1] = 0
    markers.home.assign(home)
    contacts = Contacts(
        markers, SIZE, (False, False, False), RETRACTION, segment_start=segment_start(markers), speed=SPEED
    )
    contacts.shapes.fiber.assign(np.array([0, 0, 2], np.int32))
    p = split.pose
    rows = list(split.rows)
    body_pose = pose(
        *(wp.array(a.numpy()[rows], dtype=a.dtype, device=d) for a in (p.position, p.quat, p.velocity, p.omega))
    )
    return contacts, body_pose, templates


def test_a_split_fiber_has_the_loads_of_two_bodies(device):
    """A fiber of 8 segments split by hand into slots 0 and 2 (`follow`), lying 0.6 above the
    floor with a cylinder 1.5 cells into its segment 6 (pairs, wall contacts and the backstop
    act, with lubrication): the same pairs and per-segment forces and torques (about each
    body's centre, rel. 1e-5) as its markers built as two 4-segment bodies; without `follow`
    the split fiber's loads differ."""
    split = Split(device)
    split.contacts.compute(split.pose, search=True)
    unfollowed = loads(split.contacts)
    split.contacts.follow(cuts([CHILD] + [-1] * (SLOTS - 1), device))
    split.contacts.compute(split.pose, search=True)
    force, torque = loads(split.contacts)
    diagnostics = split.contacts.diagnostics()
    assert diagnostics.active_pairs > 0 and diagnostics.wall_contacts > 0 and diagnostics.backstops > 0

    contacts, body_pose, templates = reference(split)
    contacts.compute(body_pose, search=True)
    expected_force, expected_torque = loads(contacts)
    scale = np.abs(expected_force).max()
    differences = [
        np.abs(a - b).max() / np.abs(b).max() for a, b in ((force, expected_force), (torque, expected_torque))
    ]
    print(f"largest load {scale:.4g}; force and torque differ by {differences[0]:.3g}, {differences[1]:.3g} of it")
    np.testing.assert_allclose(force, expected_force, rtol=0, atol=TOLERANCE * scale)
    np.testing.assert_allclose(torque, expected_torque, rtol=0, atol=TOLERANCE * np.abs(expected_torque).max())
    assert np.abs(force[N // 2 :]).max() > 0.1 * scale  # the fragment and the striker take loads
    pairs = {tuple(p) for p in split.contacts.pair_list().tolist()}
    assert pairs == {tuple(p) for p in contacts.pair_list().tolist()}
    assert np.abs(unfollowed[0] - expected_force).max() > 0.1 * scale

    half, _ = template_capsule(templates[1], RETRACTION)
    assert split.contacts.half_length.numpy()[[0, CHILD]] == pytest.approx([half, half], abs=1e-6)


def test_empty_slots_are_never_near_anything(device):
    """The split's empty slots 3..7 posed on the striker and moving fast: no neighbours, no
    flags, no search of their own (the schedule ignores them), no capsule after a margin or a
    follow; the loads are those of the empty slots far away."""
    split = Split(device)
    split.contacts.follow(cuts([CHILD] + [-1] * (SLOTS - 1), device))
    split.contacts.set_capsule_margin(1.0)
    split.contacts.compute(split.pose, search=True)
    far = loads(split.contacts)
    positions, velocities = split.pose.position.numpy(), split.pose.velocity.numpy()
    positions[CHILD + 1 :], velocities[CHILD + 1 :] = STRIKER, (3.0, 0.0, 0.0)
    split.pose.position.assign(positions)
    split.pose.velocity.assign(velocities)
    c = split.contacts
    c.compute(split.pose, search=True)
    for got, expected in zip(loads(c), far):
        np.testing.assert_array_equal(got, expected)
    empty = np.arange(CHILD + 1, SLOTS)
    assert np.all(c.radius.numpy()[empty] < -1e29) and np.all(c.radius.numpy()[: CHILD + 1] > 0.5 * D)
    assert np.all(c.neighbours.count.numpy()[empty] == 0) and np.all(c.near.numpy()[empty] == 0)
    ids = c.neighbours.ids.numpy().reshape(-1)[: SLOTS * 32].reshape(SLOTS, 32)
    listed = [set(ids[b, : c.neighbours.count.numpy()[b]]) for b in range(SLOTS)]
    assert not set(empty) & set().union(*listed)
    c.compute(split.pose)
    assert c.search.flag.numpy()[0] == 0  # only the empty slots move: no search


def test_every_rebuilds_the_outlines_from_the_segments(device):
    """Contacts built anew on the split's segments (as after a resume) and followed with
    `every` have the outlines of those that followed the cut, and empty slots none."""
    split = Split(device)
    split.contacts.follow(cuts([CHILD] + [-1] * (SLOTS - 1), device))
    fresh = Contacts(
        split.markers,
        SIZE,
        (False, False, False),
        RETRACTION,
        segment_start=segment_start(split.markers),
        segments=split.segments,
        speed=SPEED,
    )
    before = fresh.half_length.numpy().copy()
    fresh.follow(cuts([-1] * SLOTS, device, every=1))
    for name in ("kind", "radius", "half_length", "template_radius", "capsule_radius", "segments"):
        np.testing.assert_array_equal(getattr(fresh.shapes, name).numpy(), getattr(split.contacts.shapes, name).numpy())
    for name in ("half_length", "extent"):
        np.testing.assert_array_equal(getattr(fresh, name).numpy(), getattr(split.contacts, name).numpy())
    assert before[CHILD] == 0.0 and fresh.half_length.numpy()[CHILD] > 0.0
    assert fresh.search.steps.numpy()[0] == -1


def test_every_keeps_whole_fibers_as_built(device):
    """Fibers of 3 and 6 segments (l = 7.3, where 3 (l/2) / 3 rounds off l/2 in float32) that
    no break split keep their outlines bit for bit through `every`, as a resume needs."""
    fibers = [retracted(cylinder_template(2.0, 7.3, 0.5, n_segments=n)) for n in (3, 6)]
    markers = MarkerSet([(t, b) for b, t in enumerate(fibers)], device, capacity=4)
    contacts = Contacts(
        markers,
        SIZE,
        (False, False, False),
        RETRACTION,
        segment_start=segment_start(markers),
        segments=segment_ranges([3, 6], device, 4),
    )
    arrays = [contacts.half_length, contacts.extent, contacts.radius, contacts.shapes.half_length]
    built = [a.numpy().copy() for a in arrays]
    contacts.follow(cuts([-1] * 4, device, every=1))
    for before, after in zip(built, arrays):
        np.testing.assert_array_equal(after.numpy(), before)


def test_segments_that_do_not_fit_are_named(device):
    """Segments of another slot count, ranges that are not one a segment row, and `follow`
    without segments each raise ValueError naming what is wrong."""
    fiber = retracted(cylinder_template(D, L, 0.5, n_segments=N))
    markers = MarkerSet([(fiber, 0), (retracted(cylinder_template(D, 0.5 * L, 0.5)), 1)], device, capacity=SLOTS)
    common = (markers, SIZE, (False, False, False), RETRACTION)
    with pytest.raises(ValueError, match="segments has 4 slots"):
        Contacts(*common, segment_start=segment_start(markers), segments=segment_ranges([8, 1], device, 4))
    with pytest.raises(ValueError, match="segment_start has 8 ranges"):
        Contacts(*common, segments=segment_ranges([8, 1], device, SLOTS))  # one range a slot
    with pytest.raises(ValueError, match="follow"):
        Contacts(*common).follow(cuts([-1] * SLOTS, device))
