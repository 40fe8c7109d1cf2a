"""Helpers of the fiber tests: fibers in vacuum driven by fixed segment forces, or set in a state."""

import numpy as np
import warp as wp

from warpfib.fiber import RodModel, initial_flags

LENGTH, EI = 1.0, 1.0


def fibers(n_bodies, n_s, *, clamped, mass, model=RodModel, diameter=0.05, device="cpu", **kwargs):
    """Fibers in vacuum (no gravity, no virtual mass) of length 1 and EI = 1, unless told."""
    gravity = wp.zeros(n_bodies, dtype=wp.vec3d, device=device)
    if model is RodModel:
        kwargs = {"beta": 0.0, "marker_spacing": 0.5} | kwargs
    return model(
        n_bodies, n_s, LENGTH, diameter, mass, clamped, gravity, 0.0, bending_stiffness=EI, device=device, **kwargs
    )


def identity_quats(n_bodies, device):
    return wp.array(np.tile([0.0, 0.0, 0.0, 1.0], (n_bodies, 1)), dtype=wp.quat, device=device)


def drive(model, force, steps, quat=None):
    """`steps` steps under fixed world-frame segment forces (n_bodies, n_s, 3)."""
    d = model.device
    force = wp.array(np.asarray(force, np.float32).reshape(-1, 3), dtype=wp.vec3, device=d)
    quat = identity_quats(model.n_bodies, d) if quat is None else quat
    for k in range(steps):
        model.clock.fill_(k)  # the step the flags record
        model.step(force, None, quat)


def set_state(model, **arrays):
    """Load a state (the model's arrays by key, the rest zero) and shape it."""
    state = {f"bending/{k}": a.numpy() * 0.0 for k, a in model._state_arrays().items()}
    state |= {f"bending/{k}": np.asarray(v, np.float64).reshape(-1, 2) for k, v in arrays.items()}
    flags = initial_flags()
    model.load_state(state | {"bending/flags": flags})
