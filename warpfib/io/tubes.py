"""Tube meshes of cylinders, straight or bent along a centreline, for the playback stage.

A tube is K rings of m points, one ring perpendicular to each centreline point, closed by a cap
at each end; rings follow a rotation-minimising frame, so a bending fibre's rings never twist.
"""

import numpy as np


def _reflect(vectors, normal):
    """vectors mirrored in the plane perpendicular to normal (left as they are where normal is 0)."""
    square = np.sum(normal * normal, axis=-1, keepdims=True)
    return (
        vectors - 2.0 * np.sum(normal * vectors, axis=-1, keepdims=True) / np.where(square > 0.0, square, 1.0) * normal
    )


def _perpendicular(tangents):
    """A unit vector perpendicular to each unit tangent: body y made perpendicular (z where y is near the tangent)."""
    guess = np.where(np.abs(tangents[..., 1:2]) < 0.9, [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    normal = guess - np.sum(guess * tangents, axis=-1, keepdims=True) * tangents
    return normal / np.linalg.norm(normal, axis=-1, keepdims=True)


def tube_frames(centerlines):
    """Unit tangents and ring normals, both (n, K, 3), along (n, K, 3) centrelines.

    Normals follow the rotation-minimising frame (double reflection, Wang et al. 2008), so the
    rings do not twist as a fibre bends, however far it bends.
    """
    tangents = np.gradient(centerlines, axis=1)
    tangents /= np.linalg.norm(tangents, axis=-1, keepdims=True)
    normals = np.empty_like(tangents)
    normals[:, 0] = _perpendicular(tangents[:, 0])
    for k in range(centerlines.shape[1] - 1):
        chord = centerlines[:, k + 1] - centerlines[:, k]
        mirrored_normal = _reflect(normals[:, k], chord)
        mirrored_tangent = _reflect(tangents[:, k], chord)
        normals[:, k + 1] = _reflect(mirrored_normal, tangents[:, k + 1] - mirrored_tangent)
    return tangents, normals


def tube_points(centerlines, diameter: float, ring_points: int) -> np.ndarray:
    """(n, K m, 3) tube points: a ring of m points of diameter d perpendicular to each of the
    K centreline points of (n, K, 3) centrelines, rings in centreline order."""
    centerlines = np.asarray(centerlines, dtype=np.float64)
    tangents, normals = tube_frames(centerlines)
    ring_axes = np.stack([normals, np.cross(tangents, normals)], axis=-2)  # (n, K, 2, 3)
    angle = 2.0 * np.pi * np.arange(ring_points) / ring_points
    ring = 0.5 * diameter * np.stack([np.cos(angle), np.sin(angle)], axis=-1)  # (m, 2)
    points = np.matmul(ring, ring_axes) + centerlines[:, :, None]
    return points.reshape(len(centerlines), -1, 3)


def tube_topology(n_segments: int, ring_points: int):
    """faceVertexCounts and faceVertexIndices of one closed tube of tube_points' layout:
    outward-facing side quads, then the caps at the first and the last ring."""
    m = ring_points
    start = np.arange(n_segments)[:, None] * m + np.arange(m)[None, :]
    after = np.arange(n_segments)[:, None] * m + (np.arange(m)[None, :] + 1) % m
    quads = np.stack([start, after, after + m, start + m], axis=-1).reshape(-1)
    caps = np.concatenate([np.arange(m)[::-1], n_segments * m + np.arange(m)])
    counts = np.concatenate([np.full(n_segments * m, 4), [m, m]])
    return counts, np.concatenate([quads, caps])


def straight_centerlines(length: float, n_segments: int) -> np.ndarray:
    """(1, n_s + 1, 3) body-frame centreline of a rigid cylinder: -l/2 .. l/2 along x."""
    line = np.zeros((1, n_segments + 1, 3))
    line[0, :, 0] = np.linspace(-0.5 * length, 0.5 * length, n_segments + 1)
    return line
