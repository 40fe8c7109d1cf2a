"""Marker templates (spacing, normals, area weights, segments) and their placement kernel."""

import dataclasses

import numpy as np
import pytest
import warp as wp

from warpfib.bodies import pose, segment_ranges
from warpfib.kernels.bodies import Cuts
from warpfib.markers import MarkerSet, cylinder_template, sphere_template

# (template, requested spacing): paper-like aspect ratios, a stubby cylinder, two spheres.
TEMPLATES = {
    "cylinder_d6_l24_ns10": (lambda: cylinder_template(6.0, 24.0, spacing=0.5, n_segments=10), 0.5),
    "cylinder_d2_l8_ns3": (lambda: cylinder_template(2.0, 8.0, spacing=0.5, n_segments=3), 0.5),
    "cylinder_d3_l1_s03": (lambda: cylinder_template(3.0, 1.0, spacing=0.3), 0.3),
    "sphere_d6": (lambda: sphere_template(6.0, spacing=0.5), 0.5),
    "sphere_d3_s04": (lambda: sphere_template(3.0, spacing=0.4), 0.4),
}


@pytest.fixture(params=list(TEMPLATES), ids=list(TEMPLATES))
def template_and_spacing(request):
    make, spacing = TEMPLATES[request.param]
    return make(), spacing


def surface_area(template):
    d, length = template.diameter, template.length
    return np.pi * d**2 if template.shape == "sphere" else np.pi * d * length + 0.5 * np.pi * d**2


def nearest_neighbour_distances(points):
    p = points.astype(np.float64)
    squared = np.sum(p**2, axis=1)
    d2 = squared[:, None] + squared[None, :] - 2.0 * p @ p.T
    np.fill_diagonal(d2, np.inf)
    return np.sqrt(np.maximum(d2.min(axis=1), 0.0))


def quat_to_matrix(q):
    """Rotation matrices (n, 3, 3) of unit xyzw quaternions, the textbook formula."""
    x, y, z, w = q.T
    return np.stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(2, 0, 1)


def test_nearest_neighbours_are_about_the_requested_spacing(template_and_spacing):
    # median within 15 % of the spacing, no hole wider than 1.5 spacing, no near-coincident pair
    template, spacing = template_and_spacing
    nn = nearest_neighbour_distances(template.positions)
    assert abs(np.median(nn) / spacing - 1.0) < 0.15
    assert nn.max() < 1.5 * spacing
    assert nn.min() > 0.5 * spacing


def test_normals_are_unit_and_outward(template_and_spacing):
    template, _ = template_and_spacing
    p, n = template.positions.astype(np.float64), template.normals.astype(np.float64)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    assert np.all(np.sum(n * p, axis=1) > 0.0)
    if template.shape == "cylinder":
        side = np.abs(p[:, 0]) < 0.5 * template.length - 1e-4
        radial = p[side] * [0.0, 1.0, 1.0]
        assert np.allclose(n[side], radial / np.linalg.norm(radial, axis=1, keepdims=True), atol=1e-6)
        assert np.allclose(np.linalg.norm(radial, axis=1), 0.5 * template.diameter, atol=1e-5)
    else:
        assert np.allclose(n, p / (0.5 * template.diameter), atol=1e-6)


def test_areas_tile_a_closed_surface(template_and_spacing):
    # sum within 2 % of the analytic area; sum of a·n (zero for a closed surface) within 1e-3 of it
    template, _ = template_and_spacing
    area = surface_area(template)
    assert np.all(template.areas > 0.0)
    assert abs(template.areas.sum() / area - 1.0) < 0.02
    weighted_normals = np.sum(template.areas[:, None].astype(np.float64) * template.normals, axis=0)
    assert np.linalg.norm(weighted_normals) < 1e-3 * area


def test_volume_and_fields():
    cylinder, sphere = cylinder_template(4.0, 16.0), sphere_template(4.0)
    assert cylinder.volume == pytest.approx(np.pi * 4.0 * 16.0)
    assert sphere.volume == pytest.approx(np.pi * 64.0 / 6.0)
    assert (cylinder.shape, cylinder.n_segments, sphere.shape, sphere.length) == ("cylinder", 1, "sphere", 4.0)
    assert cylinder.positions.dtype == np.float32 and cylinder.segment.dtype == np.int32
    with pytest.raises(ValueError):
        cylinder.positions[0, 0] = 1.0  # templates are shared between bodies: read-only


@pytest.mark.parametrize("n_segments", [1, 3, 20])
def test_segments_are_contiguous_along_the_axis_with_equal_side_counts(n_segments):
    length = 48.0
    template = cylinder_template(12.0, length, spacing=0.5, n_segments=n_segments)
    x, segment = template.positions[:, 0].astype(np.float64), template.segment
    assert np.all(np.diff(segment) >= 0)  # ordered by segment
    assert set(segment) == set(range(n_segments))
    pitch = length / n_segments
    lower, upper = -0.5 * length + segment * pitch, -0.5 * length + (segment + 1) * pitch
    assert np.all((x >= lower - 1e-4) & (x <= upper + 1e-4))
    side = np.abs(x) < 0.5 * length - 1e-4
    side_counts = np.bincount(segment[side], minlength=n_segments)
    assert np.all(side_counts == side_counts[0]) and side_counts[0] > 0
    caps = ~side
    assert np.all(segment[caps & (x < 0)] == 0) and np.all(segment[caps & (x > 0)] == n_segments - 1)


@pytest.mark.parametrize(
    "make, name",
    [
        (lambda: cylinder_template(0.0, 4.0), "diameter"),
        (lambda: cylinder_template(2.0, -1.0), "length"),
        (lambda: cylinder_template(2.0, 4.0, spacing=0.0), "spacing"),
        (lambda: cylinder_template(2.0, 4.0, n_segments=0), "n_segments"),
        (lambda: cylinder_template(2.0, 4.0, n_segments=2.5), "n_segments"),
        (lambda: sphere_template(-2.0), "diameter"),
        (lambda: sphere_template(2.0, spacing=float("nan")), "spacing"),
    ],
)
def test_bad_sizes_raise_naming_the_parameter(make, name):
    with pytest.raises(ValueError, match=name):
        make()


def test_place_markers_is_the_rigid_motion_of_each_template(device):
    # float32 on the device against a float64 numpy reference: 2e-5 absolute at |x| <~ 25
    rng = np.random.default_rng(3)
    templates = {2: cylinder_template(4.0, 8.0, n_segments=4), 0: sphere_template(3.0), 4: cylinder_template(2.0, 4.0)}
    markers = MarkerSet([(t, b) for b, t in templates.items()], device=device)  # given out of body order
    n_bodies = 5  # body 1 and 3 have no markers
    quat = rng.normal(size=(n_bodies, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    position = rng.uniform(0.0, 20.0, (n_bodies, 3))
    velocity, omega = rng.normal(size=(n_bodies, 3)), rng.normal(size=(n_bodies, 3))

    def upload(values, dtype):
        return wp.array(values, dtype=dtype, device=device)

    markers.place(
        pose(upload(position, wp.vec3), upload(quat, wp.quat), upload(velocity, wp.vec3), upload(omega, wp.vec3))
    )

    counts = [templates[b].count if b in templates else 0 for b in range(n_bodies)]
    assert markers.count.numpy().tolist() == counts
    assert markers.offsets.numpy().tolist() == np.concatenate([[0], np.cumsum(counts)[:-1]]).tolist()
    body = np.repeat(np.arange(n_bodies), counts)
    assert np.array_equal(markers.body.numpy(), body)
    local = np.concatenate([templates[b].positions for b in sorted(templates)]).astype(np.float64)
    local_normal = np.concatenate([templates[b].normals for b in sorted(templates)]).astype(np.float64)
    # the bodies' segments in body order (1, 0, 4, 0, 1 a body): each marker's row of per-segment arrays
    assert markers.segment_counts.tolist() == [1, 0, 4, 0, 1] and markers.n_segment_rows == 6
    assert markers.first_segment.numpy().tolist() == [0, 1, 1, 5, 5]
    row = markers.template_start.numpy()[body] + np.arange(len(body)) - markers.offsets.numpy()[body]
    assert np.array_equal(
        markers.template_segment.numpy()[row], np.concatenate([templates[b].segment for b in sorted(templates)])
    )

    rotation = quat_to_matrix(quat)[body]
    r = np.einsum("mij,mj->mi", rotation, local)
    assert np.allclose(markers.position.numpy(), position[body] + r, atol=2e-5)
    assert np.allclose(markers.normal.numpy(), np.einsum("mij,mj->mi", rotation, local_normal), atol=2e-6)
    assert np.allclose(markers.velocity.numpy(), velocity[body] + np.cross(omega[body], r), atol=2e-5)


def test_bodies_of_one_template_share_its_rows(device):
    """The template is held once however many bodies use it; each body places its own markers."""
    shared, other = cylinder_template(2.0, 8.0, n_segments=2), sphere_template(3.0)
    markers = MarkerSet([(shared, 0), (other, 1), (shared, 2)], device=device)
    assert markers.template_position.shape[0] == shared.count + other.count
    assert markers.template_start.numpy().tolist() == [0, shared.count, 0]
    n = 3
    position = wp.array(np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [20.0, 0.0, 0.0]]), dtype=wp.vec3, device=device)
    quat = wp.array(np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), dtype=wp.quat, device=device)
    still = wp.zeros(n, dtype=wp.vec3, device=device)
    markers.place(pose(position, quat, still, still))
    placed, first = markers.position.numpy(), markers.offsets.numpy()
    np.testing.assert_array_equal(placed[first[0] : first[1]], shared.positions)
    np.testing.assert_array_equal(placed[first[1] : first[2]], other.positions + np.float32([10.0, 0.0, 0.0]))
    np.testing.assert_array_equal(placed[first[2] :], shared.positions + np.float32([20.0, 0.0, 0.0]))


def test_marker_set_rejects_bad_bodies():
    template = sphere_template(2.0)
    with pytest.raises(ValueError, match="bodies"):
        MarkerSet([(template, 0), (template, 0)], device="cpu")
    with pytest.raises(ValueError, match="bodies"):
        MarkerSet([], device="cpu")


def test_follow_hands_the_markers_of_a_cut_body_to_the_body_of_their_rows(device):
    """Fibers of 3 and 4 segments in 7 slots; body 1 breaks at joint 1, its rows 4-6 go to slot 2:
    their markers (each row one range, the row starts of the template's segments) are slot 2's,
    body 0's and row 3's stay; then slot 2 breaks at joint 2, its row 6 going to slot 3."""
    short, long = cylinder_template(2.0, 6.0, n_segments=3), cylinder_template(2.0, 8.0, n_segments=4)
    markers = MarkerSet([(short, 0), (long, 1)], device, capacity=7)
    segments = segment_ranges(markers.segment_counts[:2], device, capacity=7)
    rows = np.concatenate([short.segment, 3 + long.segment])  # each marker's segment row
    assert np.array_equal(markers.row_start.numpy(), np.searchsorted(rows, np.arange(8)))
    held = np.array([0, 0, 0, 1, 1, 1, 1], np.int32)  # per row its body
    cuts = Cuts()
    for parent, child, rows_of_child, first, count in (
        (1, 2, [4, 5, 6], [0, 3, 4], [3, 1, 3]),
        (2, 3, [6], [0, 3, 4, 6], [3, 1, 2, 1]),
    ):
        held[rows_of_child] = child
        segments.first.assign(np.pad(first, (0, 7 - len(first)), constant_values=7).astype(np.int32))
        segments.count.assign(np.pad(count, (0, 7 - len(count))).astype(np.int32))
        segments.body.assign(held)
        child_of = np.full(7, -1, np.int32)
        child_of[parent] = child
        cuts.child, cuts.every = wp.array(child_of, dtype=wp.int32, device=device), 0
        markers.follow(cuts, segments)
        assert np.array_equal(markers.body.numpy(), held[rows])


def test_follow_needs_a_capacity_and_templates_sorted_by_segment():
    template = cylinder_template(2.0, 8.0, n_segments=2)
    with pytest.raises(ValueError, match="capacity"):
        MarkerSet([(template, 0)], device="cpu").follow(Cuts(), segment_ranges([2], "cpu"))
    unsorted = dataclasses.replace(template, segment=template.segment[::-1])  # caps and rings in reverse
    with pytest.raises(ValueError, match="sorted by segment"):
        MarkerSet([(unsorted, 0)], device="cpu", capacity=2)
