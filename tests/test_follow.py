"""The parts that follow a body's segment range after a break: markers, load ranges, inside momentum.

A straight fiber of 8 segments (d = 4, l = 16) is split by hand at its middle joint into two
fragments of 4 segments, each centred on its own pose with the fiber Shape offsets that keep its
segments where they were (as the core's break leaves them: kernels/bodies.py `Segments`).
"""

import numpy as np
import pytest
import warp as wp

from warpfib.bodies import pose, quat_rotate, segment_ranges
from warpfib.fluid import Fluid, LatticeConfig
from warpfib.immersed import ImmersedBoundary, InternalMomentum
from warpfib.kernels.bodies import Cuts
from warpfib.kernels.fiber import Shape
from warpfib.markers import MarkerSet, cylinder_template

DIAMETER, LENGTH, N_S = 4.0, 16.0, 8
SLOTS = N_S  # a scene whose fibers break has a slot a segment
GRID = (28, 12, 12)  # periodic
HALF_SPLIT = 0.25 * LENGTH  # the fragments' centres lie this far from the fiber's along its axis


def upload(values, dtype, device):
    return wp.array(np.asarray(values, np.float32), dtype=dtype, device=device)


def bodies_pose(position, quat, velocity, omega, device):
    """A Pose of SLOTS rows, the given bodies first (the empty slots at rest at the origin)."""
    rows = []
    for values, width in ((position, 3), (quat, 4), (velocity, 3), (omega, 3)):
        full = np.zeros((SLOTS, width))
        full[:, -1] = 1.0 if width == 4 else 0.0
        full[: len(values)] = values
        rows.append(full)
    return pose(*(upload(v, t, device) for v, t in zip(rows, (wp.vec3, wp.quat, wp.vec3, wp.vec3))))


def segment_shape(offset, device):
    """Straight segments (quat 1, at rest in the body frame) moved by per-row offsets."""
    shape = Shape()
    shape.offset = upload(offset, wp.vec3, device)
    shape.quat = upload(np.tile([0.0, 0.0, 0.0, 1.0], (N_S, 1)), wp.quat, device)
    shape.velocity, shape.omega = (wp.zeros(N_S, dtype=wp.vec3, device=device) for _ in range(2))
    return shape


def split(segments):
    """The break at joint 4, as the core writes it: slot 0 keeps rows 0-3, slot 1 takes 4-7."""
    first, count = np.full(SLOTS, N_S, np.int32), np.zeros(SLOTS, np.int32)
    first[:2], count[:2] = [0, 4], [4, 4]
    segments.first.assign(first)
    segments.count.assign(count)
    segments.body.assign(np.repeat(np.int32([0, 1]), 4))


def cuts(child, every, device):
    c = Cuts()
    c.child, c.every = wp.array(np.asarray(child, np.int32), dtype=wp.int32, device=device), every
    return c


NO_CUT = [-1] * SLOTS
CUT_0 = [1] + [-1] * (SLOTS - 1)
SIDE = np.array([-1.0] * 4 + [1.0] * 4)  # per row: the fragment it goes to, towards -x1 or +x1
FRAGMENT_OFFSET = np.outer(-SIDE * HALF_SPLIT, [1.0, 0.0, 0.0])  # template point p -> p + offset


def fragments(centre, quat, velocity, omega):
    """The two fragments' centres and velocities (the fiber moving rigidly)."""
    centres = centre + quat_rotate(np.asarray(quat)[None], np.outer([-HALF_SPLIT, HALF_SPLIT], [1.0, 0.0, 0.0]))
    return centres, velocity + np.cross(omega, centres - centre)


def test_markers_and_load_ranges_follow_the_fragments(device):
    """After the split the markers of rows 4-7 are held by slot 1 and placed by its pose and the
    rows' new offsets where they were (2e-5 cells at |x| < 30, float32) with the same velocity;
    the load ranges of rows 4-7 take their torque about slot 1's centre, T' = T + (X - X_1) x F,
    and the range past the segment rows (an impeller's) keeps its body. No cut changes nothing;
    `every` rebuilds the bodies from Segments alone. Without the follower the markers of slot 1
    would sit 8 cells off."""
    dev = wp.get_device(device)
    template = cylinder_template(DIAMETER, LENGTH, n_segments=N_S)
    markers = MarkerSet([(template, 0)], device, capacity=SLOTS)
    segments = segment_ranges([N_S], device, capacity=SLOTS)
    angle, axis = 0.7, np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    quat = np.append(np.sin(angle / 2) * axis, np.cos(angle / 2))
    centre, velocity, omega = np.array([14.3, 6.2, 5.7]), np.array([0.01, -0.02, 0.005]), np.array([0.0, 2e-3, 1e-3])
    markers.place(bodies_pose([centre], [quat], [velocity], [omega], device), segment_shape(np.zeros((N_S, 3)), device))
    whole = [a.numpy().copy() for a in (markers.position, markers.normal, markers.velocity)]

    split(segments)
    centres, velocities = fragments(centre, quat, velocity, omega)
    parted = bodies_pose(centres, [quat] * 2, velocities, [omega] * 2, device)
    shape = segment_shape(FRAGMENT_OFFSET, device)
    markers.follow(cuts(NO_CUT, 0, device), segments)  # a step without a break: nothing to hand over
    assert not markers.body.numpy().any()
    markers.place(parted, shape)
    assert np.linalg.norm(markers.position.numpy() - whole[0], axis=1).max() > 7.9  # slot 0's pose misplaces rows 4-7
    markers.follow(cuts(CUT_0, 0, device), segments)
    held = np.where(template.segment >= 4, 1, 0)
    assert np.array_equal(markers.body.numpy(), held)
    markers.place(parted, shape)
    for placed, was in zip((markers.position, markers.normal, markers.velocity), whole):
        np.testing.assert_allclose(placed.numpy(), was, rtol=0, atol=2e-5)
    markers.body.zero_()
    markers.follow(cuts(NO_CUT, 1, device), segments)  # after a resume: every held slot
    assert np.array_equal(markers.body.numpy(), held)

    # the load ranges: one a segment row, then three stand-in impeller markers about centre row 2
    fluid = Fluid(LatticeConfig(GRID, 0.8, force_field=True), device)
    fluid.set_equilibrium(1.0, shear())
    row_start = np.searchsorted(template.segment, np.arange(N_S + 1))
    row_start[-1] = template.count
    starts = np.append(row_start, template.count + 3)
    weight = np.append(template.areas, [0.5] * 3)
    ib = ImmersedBoundary(fluid, weight, starts, np.append(np.zeros(N_S, np.int32), 2))
    impeller = np.array([[3.2, 3.1, 3.3], [4.1, 9.2, 2.8], [20.5, 2.2, 9.9]])
    pos = upload(np.concatenate([whole[0], impeller]), wp.vec3, dev)
    target = upload(np.concatenate([whole[2], np.zeros((3, 3))]), wp.vec3, dev)
    stand_in = [5.0, 5.0, 5.0]
    ib.apply(pos, target, upload([centre, centre, stand_in], wp.vec3, dev))
    force, torque = ib.segment_force.numpy().copy(), ib.segment_torque.numpy().copy()
    ib.follow(cuts(CUT_0, 0, device), segments)
    assert ib.segment_body.numpy().tolist() == [0] * 4 + [1] * 4 + [2]
    ib.apply(pos, target, upload([*centres, stand_in], wp.vec3, dev))
    assert np.array_equal(ib.segment_force.numpy(), force)
    held_by = np.repeat(centres, 4, axis=0)
    expected = torque[:N_S] + np.cross(centre - held_by, force[:N_S])
    scale = np.abs(expected).max()
    assert np.abs(expected - torque[:N_S]).max() > 0.1 * scale  # the centres matter
    # 2.3e-7 of the largest torque measured on the CPU (`python3 -m pytest -q -s tests/test_follow.py -k load`)
    print(
        f"torque about the new centres: {np.abs(ib.segment_torque.numpy()[:N_S] - expected).max() / scale:.1e} of the largest"
    )
    np.testing.assert_allclose(ib.segment_torque.numpy()[:N_S], expected, rtol=0, atol=1e-6 * scale)
    assert np.array_equal(ib.segment_torque.numpy()[N_S], torque[N_S])


def shear():
    """A periodic velocity field (x, y, z, 3) with shear, swirl and a mean stream."""
    x, y, z = np.meshgrid(*(2.0 * np.pi * (np.arange(n) + 0.5) / n for n in GRID), indexing="ij")
    return np.stack([0.01 + 0.02 * np.sin(z) * np.cos(y), 0.015 * np.cos(x), -0.01 * np.sin(x + y)], axis=-1)


def test_the_fragments_inside_momentum_adds_up_to_the_fiber_and_equals_separate_fibers(device):
    """A fiber along x1 (cut on a lattice plane, so no cell straddles the cut) in a sheared
    swirling fluid: the fragments' pieces hold the same cells as the whole fiber's, so their
    linear momentum and each segment row's add up to the fiber's exactly (fixed point) and
    their angular momentum does after moving the reference point from their centres to the
    fiber's, J = J_0 + J_1 + sum (X_f - X) x I_f (float32 levers: 1e-6 of |J| at most, 7e-9
    measured on the CPU with `python3 -m pytest -q tests/test_follow.py -k separate -s`); and
    they are two 4-segment fibers built separately, bit for bit. The empty slots hold nothing."""
    dev = wp.get_device(device)
    fluid = Fluid(LatticeConfig(GRID, 0.8, force_field=True), device)
    fluid.set_equilibrium(1.0, shear())
    centre, still = np.array([14.0, 6.2, 5.9]), np.zeros((N_S, 3))
    straight = segment_shape(still, device)
    fiber = InternalMomentum(fluid, [DIAMETER / 2], [LENGTH / 2], [0], segments=segment_ranges([N_S], device))
    fiber.measure(upload([centre], wp.vec3, dev), upload([[0, 0, 0, 1]], wp.quat, dev), straight.offset, straight.quat)

    segments = segment_ranges([N_S], device, capacity=SLOTS)
    split(segments)
    broken = InternalMomentum(fluid, [DIAMETER / 2], [LENGTH / 2], [0], segments=segments)
    centres, _ = fragments(centre, [0, 0, 0, 1], np.zeros(3), np.zeros(3))
    parted = bodies_pose(centres, [[0, 0, 0, 1]] * 2, still[:2], still[:2], device)
    moved = segment_shape(FRAGMENT_OFFSET, device)
    broken.measure(parted.position, parted.quat, moved.offset, moved.quat)
    halves = [0.25 * LENGTH] * 2
    built = InternalMomentum(fluid, [DIAMETER / 2] * 2, halves, [0, 0], segments=segment_ranges([4, 4], device))
    built.measure(parted.position[:2], parted.quat[:2], straight.offset, straight.quat)

    linear, angular = broken.linear.numpy(), broken.angular.numpy()
    assert linear.shape[0] == SLOTS and not linear[2:].any() and not angular[2:].any()
    assert np.array_equal(linear[:2], built.linear.numpy())
    assert np.array_equal(angular[:2], built.angular.numpy())
    assert np.array_equal(broken.segment_linear.numpy(), built.segment_linear.numpy())
    assert np.array_equal(broken.segment_linear.numpy(), fiber.segment_linear.numpy())
    assert np.array_equal(linear[:2].sum(axis=0), fiber.linear.numpy()[0])
    (i_f, j_f), (i_w, j_w) = (m.totals() for m in (broken, fiber))
    assert np.abs(i_f[0] - i_f[1]).max() > 0.1 * np.abs(i_w).max()  # the field tells the halves apart
    about_fiber = j_f[:2].sum(axis=0) + np.cross(centres - centre, i_f[:2]).sum(axis=0)
    error = np.abs(about_fiber - j_w[0]).max() / np.abs(j_w[0]).max()
    print(f"angular momentum about the fiber's centre: relative error {error:.1e}")
    assert np.abs(j_f[:2].sum(axis=0) - j_w[0]).max() > 0.1 * np.abs(j_w[0]).max()  # the reference point matters
    assert error < 1e-6


@pytest.mark.parametrize("angle", [0.4, 1.1])
def test_a_turned_fiber_s_fragments_hold_the_momentum_of_separate_fibers(device, angle):
    """Turned and off the lattice planes, the fragments' pieces are those of two 4-segment
    fibers built separately up to float32 rounding of the body-frame coordinates (cells whose
    nearest piece is a tie may change hands): 1e-7 of the largest momentum, 1.7e-8 measured on
    the CPU (`python3 -m pytest -q tests/test_follow.py -k turned`)."""
    fluid = Fluid(LatticeConfig(GRID, 0.8, force_field=True), device)
    fluid.set_equilibrium(1.0, shear())
    axis = np.array([0.2, 0.5, 0.8]) / np.linalg.norm([0.2, 0.5, 0.8])
    quat = np.append(np.sin(angle / 2) * axis, np.cos(angle / 2))
    centres, _ = fragments(np.array([14.3, 6.2, 5.9]), quat, np.zeros(3), np.zeros(3))
    still = np.zeros((N_S, 3))
    parted = bodies_pose(centres, [quat] * 2, still[:2], still[:2], device)
    segments = segment_ranges([N_S], device, capacity=SLOTS)
    split(segments)
    broken = InternalMomentum(fluid, [DIAMETER / 2], [LENGTH / 2], [0], segments=segments)
    moved, straight = segment_shape(FRAGMENT_OFFSET, device), segment_shape(still, device)
    broken.measure(parted.position, parted.quat, moved.offset, moved.quat)
    halves = [0.25 * LENGTH] * 2
    built = InternalMomentum(fluid, [DIAMETER / 2] * 2, halves, [0, 0], segments=segment_ranges([4, 4], device))
    built.measure(parted.position[:2], parted.quat[:2], straight.offset, straight.quat)
    for got, want in zip(broken.totals(), built.totals()):
        np.testing.assert_allclose(got[:2], want, rtol=0, atol=1e-7 * np.abs(want).max())


def test_inside_momentum_wants_the_bodies_as_built():
    """Per-body sizes are those of the bodies as built (the homes of the segment rows)."""
    fluid = Fluid(LatticeConfig(GRID, 0.8, force_field=True), "cpu")
    segments = segment_ranges([N_S], "cpu", capacity=SLOTS)
    with pytest.raises(ValueError, match="radius"):
        InternalMomentum(fluid, [DIAMETER / 2] * 2, [LENGTH / 2] * 2, [0, 0], segments=segments)
