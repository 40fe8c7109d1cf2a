"""Segment motions of a deflected cylinder (paper Fig. 3) and the deformed-marker placement kernel."""

import numpy as np
import pytest
import warp as wp

from warpfib.beam import BeamOperator, segment_transforms
from warpfib.bodies import quat_rotate
from warpfib.markers import MarkerSet, cylinder_template, sphere_template

LENGTH, DIAMETER = 24.0, 6.0


def deflected_edges(n_s, peak, seed=0, n_bodies=3):
    """Edge deflections of beams under random loads, scaled to max |w_e| = peak (n, n_s + 1, 2)."""
    beam = BeamOperator(n_s, LENGTH)
    load = np.random.default_rng(seed).normal(size=(n_bodies, n_s, 2))
    edges = beam.edge_deflections(beam.deflect(load, 1.0))
    return edges * peak / np.abs(edges).max(axis=(1, 2), keepdims=True)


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
def test_segments_stay_connected_and_edges_keep_their_deflection(n_s):
    # gap between neighbouring segment ends < 1e-6 ℓ; the joints' lateral position is w_e and
    # the centreline point at x1 = 0 stays at x1 = 0, both to 1e-12 ℓ (float64)
    edges = deflected_edges(n_s, peak=0.05 * LENGTH)
    offset, quat = segment_transforms(edges, LENGTH)
    low, high = segment_ends(offset, quat, n_s)
    assert np.abs(high[:, :-1] - low[:, 1:]).max() < 1e-6 * LENGTH
    joints = np.concatenate([low[:, :1], high], axis=1)
    assert np.abs(joints[..., 1:] - edges).max() < 1e-12 * LENGTH
    middle = 0.5 * (joints[:, n_s // 2, 0] + joints[:, (n_s + 1) // 2, 0])
    assert np.abs(middle).max() < 1e-12 * LENGTH


def test_centreline_keeps_its_length_and_shortens_at_second_order():
    # segment lengths kept to 1e-12 ℓ; the end-to-end shortening along x1 is Σ Δx1 |σ|²/2 within 1 %
    # and grows 4x (3.95 … 4.05) when w doubles: the length change is second order in w/ℓ
    n_s = 20
    shortening = []
    for peak in (0.01 * LENGTH, 0.02 * LENGTH):
        edges = deflected_edges(n_s, peak)
        offset, quat = segment_transforms(edges, LENGTH)
        low, high = segment_ends(offset, quat, n_s)
        assert np.abs(np.linalg.norm(high - low, axis=-1) - LENGTH / n_s).max() < 1e-12 * LENGTH
        chord = high[:, -1, 0] - low[:, 0, 0]
        shortening.append(LENGTH - chord)
        slope = np.diff(edges, axis=1) / (LENGTH / n_s)
        small_slope = 0.5 * (LENGTH / n_s) * np.sum(slope**2, axis=(1, 2))
        assert shortening[-1] == pytest.approx(small_slope, rel=0.01)
    ratio = shortening[1] / shortening[0]
    assert np.all((ratio > 3.95) & (ratio < 4.05)), ratio


def test_doubling_the_load_doubles_w_and_the_marker_displacement_to_first_order():
    # w exactly linear (1e-13); marker displacement d under a settling-like load (cosine in x2,
    # balanced sine in x3) at max|w| = 0.01 ℓ, max slope 0.05: |d(2a) − 2 d(a)| below 5 % of
    # |2 d(a)| (measured 3.5 %), and that departure is second order: it grows 4x (3.6 … 4.4)
    n_s = 20
    beam = BeamOperator(n_s, LENGTH)
    template = cylinder_template(DIAMETER, LENGTH, n_segments=n_s)
    phase = 2.0 * np.pi * beam.nodes / LENGTH
    load = np.stack([np.cos(phase), np.sin(phase) - 6.0 / np.pi * beam.nodes / LENGTH], axis=-1)[None]
    w1 = beam.deflect(load, 1.0)
    unit = 0.01 * LENGTH / np.abs(w1).max()

    def displacement(scale):
        w = beam.deflect(scale * unit * load, 1.0)
        offset, quat = segment_transforms(beam.edge_deflections(w), LENGTH)
        return w, deform(template.positions, template.segment, offset[0], quat[0]) - template.positions

    (wa, da), (wb, db), (_, dc) = displacement(1.0), displacement(2.0), displacement(4.0)
    assert np.abs(wb - 2.0 * wa).max() < 1e-13 * np.abs(wb).max()
    departure = [np.abs(db - 2.0 * da).max(), np.abs(dc - 2.0 * db).max()]
    assert departure[0] < 0.05 * np.abs(2.0 * da).max()
    assert 3.6 < departure[1] / departure[0] < 4.4


def upload_pose(rng, n_bodies, device):
    quat = rng.normal(size=(n_bodies, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    pose = {
        "position": rng.uniform(0.0, 20.0, (n_bodies, 3)),
        "quat": quat,
        "velocity": rng.normal(size=(n_bodies, 3)),
        "omega": rng.normal(size=(n_bodies, 3)),
    }
    types = {"position": wp.vec3, "quat": wp.quat, "velocity": wp.vec3, "omega": wp.vec3}
    return pose, [wp.array(pose[k], dtype=types[k], device=device) for k in types]


def upload_transforms(offset, quat, device):
    return (
        wp.array(offset.reshape(-1, 3), dtype=wp.vec3, device=device),
        wp.array(quat.reshape(-1, 4), dtype=wp.quat, device=device),
    )


def test_zero_deflection_places_exactly_the_rigid_markers(device):
    # bit-identical positions, normals and velocities to place_markers
    n_s, n_bodies = 10, 3
    markers = MarkerSet([(cylinder_template(DIAMETER, LENGTH, n_segments=n_s), b) for b in range(n_bodies)], device)
    _, pose = upload_pose(np.random.default_rng(4), n_bodies, device)
    offset, quat = segment_transforms(np.zeros((n_bodies, n_s + 1, 2)), LENGTH)
    assert not offset.any() and np.array_equal(quat, np.tile([0.0, 0.0, 0.0, 1.0], (n_bodies, n_s, 1)))
    markers.place(*pose)
    rigid = [a.numpy().copy() for a in (markers.position, markers.normal, markers.velocity)]
    markers.place(*pose, *upload_transforms(offset, quat, device))
    deformed = [a.numpy() for a in (markers.position, markers.normal, markers.velocity)]
    for r, d in zip(rigid, deformed):
        assert np.array_equal(r, d)


def test_deformed_kernel_matches_the_numpy_reference(device):
    # float32 on the device against float64 numpy: 2e-5 absolute at |x| <~ 35 (as place_markers)
    n_s = 10
    rng = np.random.default_rng(8)
    templates = {0: cylinder_template(DIAMETER, LENGTH, n_segments=n_s), 1: sphere_template(3.0),
                 2: cylinder_template(DIAMETER, LENGTH, n_segments=n_s)}  # fmt: skip
    markers = MarkerSet([(t, b) for b, t in templates.items()], device)
    assert markers.n_segments == n_s
    pose, arrays = upload_pose(rng, 3, device)
    edges = deflected_edges(n_s, peak=0.5 * DIAMETER, seed=9)
    offset, quat = segment_transforms(edges, LENGTH)
    markers.place(*arrays, *upload_transforms(offset, quat, device))

    position, normal, velocity = [], [], []
    for b, t in templates.items():
        local = deform(t.positions, t.segment, offset[b], quat[b])
        local_normal = quat_rotate(quat[b][t.segment], t.normals.astype(np.float64))
        body_quat = np.broadcast_to(pose["quat"][b], (t.count, 4))
        r = quat_rotate(body_quat, local)
        position.append(pose["position"][b] + r)
        normal.append(quat_rotate(body_quat, local_normal))
        velocity.append(pose["velocity"][b] + np.cross(pose["omega"][b], r))
    assert np.allclose(markers.position.numpy(), np.concatenate(position), rtol=0, atol=2e-5)
    assert np.allclose(markers.normal.numpy(), np.concatenate(normal), rtol=0, atol=2e-6)
    assert np.allclose(markers.velocity.numpy(), np.concatenate(velocity), rtol=0, atol=2e-5)
    segment = markers.segment.numpy()
    assert np.array_equal(markers.global_segment.numpy(), markers.body.numpy() * n_s + segment)


def test_place_rejects_half_or_short_segment_transforms():
    markers = MarkerSet([(cylinder_template(2.0, 8.0, n_segments=4), 0)], "cpu")
    _, pose = upload_pose(np.random.default_rng(0), 1, "cpu")
    offset, quat = upload_transforms(*segment_transforms(np.zeros((1, 5, 2)), 8.0), "cpu")
    with pytest.raises(ValueError, match="segment_quat"):
        markers.place(*pose, segment_offset=offset)
    short = wp.zeros(3, dtype=wp.quat, device="cpu")
    with pytest.raises(ValueError, match="segment_quat"):
        markers.place(*pose, offset, short)


def test_segment_steeper_than_its_length_raises():
    edges = np.zeros((2, 5, 2))
    edges[1, 2, 0] = 3.0  # Δx1 = 2: slope 1.5 on body 1
    with pytest.raises(ValueError, match=r"bodies \[1\]"):
        segment_transforms(edges, 8.0)
