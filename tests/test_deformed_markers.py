"""Segment motions of a deflected cylinder (paper Fig. 3, the linear beam's shape kernel) and the
deformed-marker placement kernel."""

import numpy as np
import pytest
import warp as wp
from shapes import DIAMETER, LENGTH, linear_shape

from warpfib.beam import BeamOperator
from warpfib.bodies import pose, quat_rotate
from warpfib.kernels.fiber import Shape
from warpfib.markers import MarkerSet, cylinder_template, sphere_template


def deflections(n_s, peak, seed=0, n_bodies=3):
    """Nodal deflections of beams under random loads, scaled to max |w_e| = peak (n, n_s, 2)."""
    beam = BeamOperator(n_s, LENGTH)
    w = beam.deflect(np.random.default_rng(seed).normal(size=(n_bodies, n_s, 2)), 1.0)
    return w * peak / np.abs(beam.edge_deflections(w)).max(axis=(1, 2), keepdims=True)


def segment_ends(offset, quat, n_s):
    """Both centreline ends of every segment after its motion: (n, n_s, 3) each, float64."""
    h = LENGTH / n_s
    centre = np.zeros((n_s, 3))
    centre[:, 0] = -0.5 * LENGTH + (np.arange(n_s) + 0.5) * h
    half = np.array([0.5 * h, 0.0, 0.0])
    return offset + quat_rotate(quat, centre - half), offset + quat_rotate(quat, centre + half)


def deform(positions, segment, offset, quat):
    """Reference: body-frame markers of one body moved by their segment's motion, p' = R_s p + t_s."""
    return offset[segment] + quat_rotate(quat[segment], positions.astype(np.float64))


@pytest.mark.parametrize("n_s", [10, 11])
def test_segments_stay_connected_and_edges_keep_their_deflection(device, n_s):
    # gap between neighbouring segment ends < 1e-5 ℓ (float32 transforms); the edges' lateral
    # position is w_e and the centreline point at x1 = 0 stays at x1 = 0, both to 1e-12 ℓ (float64)
    w = deflections(n_s, peak=0.05 * LENGTH)
    offset, quat, edges = linear_shape(w, device)
    low, high = segment_ends(offset, quat, n_s)
    assert np.abs(high[:, :-1] - low[:, 1:]).max() < 1e-5 * LENGTH
    assert np.abs(np.concatenate([low[:, :1], high], axis=1) - edges).max() < 1e-5 * LENGTH
    assert np.abs(edges[..., 1:] - BeamOperator(n_s, LENGTH).edge_deflections(w)).max() < 1e-12 * LENGTH
    middle = 0.5 * (edges[:, n_s // 2, 0] + edges[:, (n_s + 1) // 2, 0])
    assert np.abs(middle).max() < 1e-12 * LENGTH


def test_clamped_end_stays_in_place(device):
    # a cantilever's edge 0 stays at x1 = -ℓ/2 with no lateral deflection, exactly
    w = deflections(8, peak=0.1 * LENGTH)
    w = np.concatenate([np.zeros((3, 1, 2)), w[:, 1:]], axis=1)  # w_0 = 0, as the clamped operator gives
    _, _, edges = linear_shape(w, device, clamped=True)
    assert np.array_equal(edges[:, 0], np.tile([-0.5 * LENGTH, 0.0, 0.0], (3, 1)))


def test_centreline_keeps_its_length_and_shortens_at_second_order(device):
    # segment lengths kept to 1e-12 ℓ; the end-to-end shortening along x1 is Σ Δx1 |σ|²/2 within 1 %
    # and grows 4x (3.95 … 4.05) when w doubles: the length change is second order in w/ℓ
    n_s = 20
    shortening = []
    for peak in (0.01 * LENGTH, 0.02 * LENGTH):
        _, _, edges = linear_shape(deflections(n_s, peak), device)
        assert np.abs(np.linalg.norm(np.diff(edges, axis=1), axis=-1) - LENGTH / n_s).max() < 1e-12 * LENGTH
        shortening.append(LENGTH - (edges[:, -1, 0] - edges[:, 0, 0]))
        slope = np.diff(edges[..., 1:], axis=1) / (LENGTH / n_s)
        small_slope = 0.5 * (LENGTH / n_s) * np.sum(slope**2, axis=(1, 2))
        assert shortening[-1] == pytest.approx(small_slope, rel=0.01)
    ratio = shortening[1] / shortening[0]
    assert np.all((ratio > 3.95) & (ratio < 4.05)), ratio


def test_doubling_the_load_doubles_w_and_the_marker_displacement_to_first_order(device):
    # marker displacement d under a settling-like load (cosine in x2, balanced sine in x3) at
    # max|w| = 0.01 ℓ, max slope 0.05: |d(2a) − 2 d(a)| below 5 % of |2 d(a)| (measured 3.5 %),
    # and that departure is second order: it grows 4x (3.6 … 4.4)
    n_s = 20
    beam = BeamOperator(n_s, LENGTH)
    template = cylinder_template(DIAMETER, LENGTH, n_segments=n_s)
    phase = 2.0 * np.pi * beam.nodes / LENGTH
    load = np.stack([np.cos(phase), np.sin(phase) - 6.0 / np.pi * beam.nodes / LENGTH], axis=-1)[None]
    w1 = beam.deflect(load, 1.0)
    unit = 0.01 * LENGTH / np.abs(w1).max()

    def displacement(scale):
        offset, quat, _ = linear_shape(beam.deflect(scale * unit * load, 1.0), device)
        return deform(template.positions, template.segment, offset[0], quat[0]) - template.positions

    da, db, dc = displacement(1.0), displacement(2.0), displacement(4.0)
    departure = [np.abs(db - 2.0 * da).max(), np.abs(dc - 2.0 * db).max()]
    assert departure[0] < 0.05 * np.abs(2.0 * da).max()
    assert 3.6 < departure[1] / departure[0] < 4.4


def upload_pose(rng, n_bodies, device):
    quat = rng.normal(size=(n_bodies, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    values = {
        "position": rng.uniform(0.0, 20.0, (n_bodies, 3)),
        "quat": quat,
        "velocity": rng.normal(size=(n_bodies, 3)),
        "omega": rng.normal(size=(n_bodies, 3)),
    }
    types = {"position": wp.vec3, "quat": wp.quat, "velocity": wp.vec3, "omega": wp.vec3}
    return values, pose(*(wp.array(values[k], dtype=types[k], device=device) for k in types))


def upload_shape(offset, quat, velocity, omega, device):
    """The bent shape as the markers read it (kernels/fiber.py `Shape`): per segment offset, quat
    and the velocity field velocity + omega × p (body frame)."""
    shape = Shape()
    shape.offset, shape.velocity, shape.omega = (
        wp.array(v.reshape(-1, 3), dtype=wp.vec3, device=device) for v in (offset, velocity, omega)
    )
    shape.quat = wp.array(quat.reshape(-1, 4), dtype=wp.quat, device=device)
    return shape


def test_zero_deflection_places_the_rigid_markers(device):
    """The straight shape is offset 0 and quat (0, 0, 0, 1) exactly on the CPU, and its markers
    are those of place_markers, bit-identical there. On a GPU the compiler contracts the two kernels'
    multiply-adds differently, so there they agree to 4 float32 ulps of the largest coordinate
    (each output is a chain of ~10 float32 operations on values below it)."""
    n_s, n_bodies = 10, 3
    markers = MarkerSet([(cylinder_template(DIAMETER, LENGTH, n_segments=n_s), b) for b in range(n_bodies)], device)
    _, body_pose = upload_pose(np.random.default_rng(4), n_bodies, device)
    offset, quat, _ = linear_shape(np.zeros((n_bodies, n_s, 2)), device)
    straight = np.tile([0.0, 0.0, 0.0, 1.0], (n_bodies, n_s, 1))
    if wp.get_device(device).is_cpu:
        assert not offset.any() and np.array_equal(quat, straight)
    else:  # 4e-16 cells measured on an H200: the segment centres summed along the chain with FMAs
        assert np.abs(offset).max() <= 4.0 * np.finfo(np.float32).eps * LENGTH
        assert np.abs(quat - straight).max() <= 4.0 * np.finfo(np.float32).eps
    markers.place(body_pose)
    rigid = [a.numpy().copy() for a in (markers.position, markers.normal, markers.velocity)]
    still = np.zeros_like(offset)  # at rest in the body frame
    markers.place(body_pose, upload_shape(offset, quat, still, still, device))
    deformed = [a.numpy() for a in (markers.position, markers.normal, markers.velocity)]
    for r, d in zip(rigid, deformed):
        if wp.get_device(device).is_cpu:
            assert np.array_equal(r, d)
        else:
            assert np.abs(r - d).max() <= 4.0 * np.finfo(np.float32).eps * np.abs(r).max()


def test_deformed_kernel_matches_the_numpy_reference(device):
    # float32 on the device against float64 numpy: 2e-5 absolute at |x| <~ 35 (as place_markers);
    # velocities u = V + ω × r + R (v_s + ω_s × p') with random segment velocities. The bodies'
    # segments follow each other, 3, 1, 5 and 3 a body: a marker reads its own body's rows.
    rng = np.random.default_rng(8)
    short = cylinder_template(DIAMETER, LENGTH, n_segments=3)  # bodies 0 and 3 share its rows
    templates = {0: short, 1: sphere_template(3.0), 2: cylinder_template(DIAMETER, LENGTH, n_segments=5), 3: short}
    markers = MarkerSet([(t, b) for b, t in templates.items()], device)
    assert markers.segment_counts.tolist() == [3, 1, 5, 3] and markers.n_segment_rows == 12
    values, body_pose = upload_pose(rng, len(templates), device)
    offset, quat = {}, {}  # per body its segments' motion
    for b, t in templates.items():
        if t.n_segments == 1:  # the sphere's one segment: turned and moved as a whole
            offset[b], quat[b] = rng.normal(size=(1, 3)), rng.normal(size=(1, 4))
            quat[b] /= np.linalg.norm(quat[b])
        else:
            bent = linear_shape(deflections(t.n_segments, peak=0.5 * DIAMETER, seed=9 + b, n_bodies=1), device)
            offset[b], quat[b] = bent[0][0], bent[1][0]
    segment_velocity, segment_omega = rng.normal(size=(2, 12, 3))
    rows = np.cumsum([0] + markers.segment_counts.tolist())
    shape = upload_shape(
        np.concatenate(list(offset.values())),
        np.concatenate(list(quat.values())),
        segment_velocity,
        segment_omega,
        device,
    )
    markers.place(body_pose, shape)

    position, normal, velocity = [], [], []
    for b, t in templates.items():
        local = deform(t.positions, t.segment, offset[b], quat[b])
        local_normal = quat_rotate(quat[b][t.segment], t.normals.astype(np.float64))
        own = slice(rows[b], rows[b + 1])
        local_velocity = segment_velocity[own][t.segment] + np.cross(segment_omega[own][t.segment], local)
        body_quat = np.broadcast_to(values["quat"][b], (t.count, 4))
        r = quat_rotate(body_quat, local)
        position.append(values["position"][b] + r)
        normal.append(quat_rotate(body_quat, local_normal))
        velocity.append(
            values["velocity"][b] + np.cross(values["omega"][b], r) + quat_rotate(body_quat, local_velocity)
        )
    assert np.allclose(markers.position.numpy(), np.concatenate(position), rtol=0, atol=2e-5)
    assert np.allclose(markers.normal.numpy(), np.concatenate(normal), rtol=0, atol=2e-6)
    assert np.allclose(markers.velocity.numpy(), np.concatenate(velocity), rtol=0, atol=2e-5)


def test_place_rejects_short_poses_and_shapes():
    markers = MarkerSet([(cylinder_template(2.0, 8.0, n_segments=4), 0)], "cpu")
    _, body_pose = upload_pose(np.random.default_rng(0), 1, "cpu")
    body_pose.quat = wp.zeros(0, dtype=wp.quat, device="cpu")
    with pytest.raises(ValueError, match=r"pose\.quat has 0 entries; this marker set needs 1 \(n_bodies\)"):
        markers.place(body_pose)
    _, body_pose = upload_pose(np.random.default_rng(0), 1, "cpu")
    still = np.zeros((1, 4, 3))
    shape = upload_shape(still, np.tile([0.0, 0.0, 0.0, 1.0], (1, 4, 1)), still, still, "cpu")
    shape.omega = wp.zeros(3, dtype=wp.vec3, device="cpu")
    with pytest.raises(
        ValueError, match=r"shape\.omega has 3 entries; this marker set needs 4 \(the bodies' segments\)"
    ):
        markers.place(body_pose, shape)
    shape.omega = None
    with pytest.raises(ValueError, match=r"shape\.omega has 0 entries"):
        markers.place(body_pose, shape)
