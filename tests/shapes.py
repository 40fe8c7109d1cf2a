"""Bent cylinder shapes for tests: the linear beam's shape kernel run on given deflections."""

import numpy as np
import warp as wp

from warpfib.fiber import LinearBeamModel, initial_flags

LENGTH, DIAMETER = 24.0, 6.0


def linear_shape(w, device="cpu", clamped=False, length=LENGTH, diameter=DIAMETER):
    """The linear beam's shape of nodal deflections w (n, n_s, 2), as the device writes it:
    (offset (n, n_s, 3), quat (n, n_s, 4) float64 copies of the float32 arrays, edges (n, n_s + 1, 3))."""
    n, n_s, _ = w.shape
    gravity = wp.zeros(n, dtype=wp.vec3d, device=device)
    model = LinearBeamModel(n, n_s, length, diameter, 1.0, clamped, gravity, 0.0, bending_stiffness=1.0, device=device)
    flags = initial_flags()
    model.load_state({"bending/deflection": w.reshape(-1, 2), "bending/flags": flags})
    s = model.shape
    offset = s.offset.numpy().astype(np.float64).reshape(n, n_s, 3)
    quat = s.quat.numpy().astype(np.float64).reshape(n, n_s, 4)
    return offset, quat, model.edges()
