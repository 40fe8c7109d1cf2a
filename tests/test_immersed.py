"""Immersed-boundary coupling against analytic drag, no-slip and momentum balance."""

import dataclasses

import numpy as np
import pytest
import warp as wp

from warpfib.fluid import Fluid, LatticeConfig
from warpfib.immersed import ImmersedBoundary
from warpfib.markers import cylinder_template, sphere_template

RETRACTION = 0.3  # markers sit 0.3 cells inside the surface (Breugem 2012)


def fixed_body(fluid, template, centre, iterations):
    """An immersed boundary for one body held still at `centre`."""
    pos = template.positions - RETRACTION * template.normals + np.asarray(centre, np.float32)
    order = np.argsort(template.segment, kind="stable")
    counts = np.bincount(template.segment, minlength=template.n_segments)
    start = np.concatenate([[0], np.cumsum(counts)])
    ib = ImmersedBoundary(fluid, template.areas[order], start, np.zeros(template.n_segments, np.int32), iterations)
    d = fluid.device
    arrays = (
        wp.array(pos[order].astype(np.float32), dtype=wp.vec3, device=d),
        wp.zeros(len(pos), dtype=wp.vec3, device=d),
        wp.array([centre], dtype=wp.vec3, device=d),
    )
    return ib, arrays


def run_steady(fluid, ib, arrays, tol=1e-5, chunk=250, max_steps=20_000):
    prev = 0.0
    while fluid.steps < max_steps:
        for _ in range(chunk):
            ib.apply(*arrays)
            fluid.step()
        mean = fluid.velocity()[..., 0].mean()
        if abs(mean - prev) < tol * abs(mean):
            return mean
        prev = mean
    raise AssertionError("no steady state")


def trilinear(u, x):
    """Numpy trilinear interpolation of a periodic field u[x, y, z] at points x (nodes at i + 1/2)."""
    s = x - 0.5
    b = np.floor(s).astype(int)
    f = s - b
    n = np.array(u.shape[:3])
    out = 0.0
    for c in range(8):
        o = np.array([c & 1, (c >> 1) & 1, (c >> 2) & 1])
        w = np.prod(np.where(o, f, 1.0 - f), axis=1)
        idx = (b + o) % n
        out = out + w[:, None] * u[idx[:, 0], idx[:, 1], idx[:, 2]]
    return out


def test_sphere_drag_matches_periodic_array(device):
    """Drag of a fixed sphere in a periodic cube (Hasimoto 1959, Sangani & Acrivos 1982):

    F = 6 pi mu a U K(c), 1/K = 1 - 1.7601 c^(1/3) + c - 1.5593 c^2 + 3.9799 c^(8/3) - 3.0734 c^(10/3),
    c the sphere's volume fraction and U the superficial velocity. At steady state the drag is the
    body force on the whole box, g L^3.
    """
    n, d, tau, g = 16, 6.0, 1.5, 1e-6
    fluid = Fluid(LatticeConfig((n, n, n), tau, force_field=True, body_force=(g, 0.0, 0.0)), device)
    fluid.set_equilibrium()
    ib, arrays = fixed_body(fluid, sphere_template(d), (n / 2,) * 3, iterations=3)
    U = run_steady(fluid, ib, arrays)
    c = np.pi / 6 * d**3 / n**3
    K = 1.0 / (1 - 1.7601 * c ** (1 / 3) + c - 1.5593 * c**2 + 3.9799 * c ** (8 / 3) - 3.0734 * c ** (10 / 3))
    nu = (tau - 0.5) / 3.0
    drag = g * n**3
    print(f"drag / (6 pi mu a U K) = {drag / (6 * np.pi * nu * (d / 2) * U * K):.4f}")
    assert ib.segment_force.numpy()[:, 0].sum() == pytest.approx(drag, rel=1e-3)  # steady: the drag balances g L^3
    assert drag == pytest.approx(6 * np.pi * nu * (d / 2) * U * K, rel=0.05)


def test_no_slip_on_fixed_cylinder(device):
    """Mean marker slip |u(X_m)| past a fixed cylinder, relative to the superficial velocity U.

    The box is tight (blockage 3/4 across y), so U is well below the speeds near the body: the
    slip measured here is 4.9 % of U with one forcing iteration and 3.3 % with three. More
    iterations must lower it.
    """
    shape = (20, 16, 12)
    cyl = cylinder_template(6.0, 12.0, n_segments=4)
    rot = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], np.float32)  # axis (body x) across the flow
    cyl = dataclasses.replace(cyl, positions=cyl.positions @ rot.T, normals=cyl.normals @ rot.T)
    slips = []
    for iterations in (1, 3):
        fluid = Fluid(LatticeConfig(shape, 1.0, force_field=True, body_force=(2e-6, 0.0, 0.0)), device)
        fluid.set_equilibrium()
        ib, arrays = fixed_body(fluid, cyl, (10.0, 8.0, 6.0), iterations)
        U = run_steady(fluid, ib, arrays)
        slip = np.linalg.norm(trilinear(fluid.velocity(), arrays[0].numpy()), axis=1).mean() / U
        print(f"iterations={iterations}: mean slip {slip:.2e} of U")
        slips.append(slip)
    assert slips[0] < 0.06
    assert slips[1] < 0.8 * slips[0]


def raw_momentum(fluid):
    """sum over cells and directions of f_q c_q, in float64."""
    from warpfib.kernels.lattice import C

    g = fluid.populations.numpy().astype(np.float64)
    return np.einsum("qzyx,qa->a", g, C.astype(np.float64))


def test_fluid_momentum_change_equals_ib_force(device):
    """Periodic box: one step changes the fluid momentum by exactly the spread force (+ body force)."""
    shape = (12, 12, 12)
    fluid = Fluid(LatticeConfig(shape, 0.8, force_field=True, body_force=(1e-5, 0.0, 0.0)), device)
    rng = np.random.default_rng(3)
    fluid.set_equilibrium(1.0, 0.01 * rng.standard_normal((*shape, 3)))
    ib, (pos, target, centre) = fixed_body(fluid, sphere_template(5.0), (6.2, 5.9, 6.1), iterations=2)
    target.assign(np.tile(np.float32([0.02, -0.01, 0.005]), (ib.n_markers, 1)))
    ib.apply(pos, target, centre)
    before = raw_momentum(fluid)
    fluid.step()
    change = raw_momentum(fluid) - before
    ib_force = -ib.segment_force.numpy().astype(np.float64).sum(axis=0)  # force on the fluid
    expected = ib_force + np.array([1e-5, 0.0, 0.0]) * fluid.cells
    np.testing.assert_allclose(fluid.force.numpy().astype(np.float64).sum(axis=(0, 1, 2)), ib_force, rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(change, expected, rtol=1e-4, atol=1e-6)


def test_internal_momentum_of_uniform_and_rotating_fluid(device):
    """Fluid in rigid motion u = U + w x (x - c): the integral gives V U and I_f w (5 %)."""
    from warpfib.bodies import cylinder_inertia, quat_rotate
    from warpfib.immersed import InternalMomentum

    n = 32
    fluid = Fluid(LatticeConfig((n, n, n), 0.8, force_field=True), device)
    c = np.array([16.3, 15.8, 16.1])
    U, w = np.array([0.01, -0.005, 0.002]), np.array([1e-4, 3e-4, -2e-4])
    x = np.stack(np.meshgrid(*(np.arange(n) + 0.5,) * 3, indexing="ij"), axis=-1)
    fluid.set_equilibrium(1.0, U + np.cross(w, x - c))
    quat = np.array([0.2, -0.3, 0.1, 0.9])
    quat /= np.linalg.norm(quat)
    d, length = 8.0, 20.0
    inside = InternalMomentum(fluid, [d / 2], [length / 2], [0])
    dev = fluid.device
    inside.measure(wp.array([c], dtype=wp.vec3, device=dev), wp.array([quat], dtype=wp.quat, device=dev))
    linear, angular = inside.totals()
    volume = np.pi * d**2 * length / 4
    np.testing.assert_allclose(linear[0], volume * U, rtol=0.05)
    # inertia of the fluid cylinder in the world frame: R diag(I) R^T
    R = np.stack([quat_rotate(quat[None], e)[0] for e in np.eye(3)], axis=1)
    inertia = R @ np.diag(cylinder_inertia(np.array([volume]), d, length)[0]) @ R.T
    np.testing.assert_allclose(angular[0], inertia @ w, rtol=0.05, atol=0.02 * np.abs(inertia @ w).max())


def test_spreading_gives_the_same_field_on_every_run(device):
    """Fixed-point spreading: the force field does not depend on the order markers arrive in
    (on a GPU, float atomics would make repeated applications differ in the last bits)."""
    shape = (12, 12, 12)
    fluid = Fluid(LatticeConfig(shape, 0.8, force_field=True), device)
    rng = np.random.default_rng(5)
    fluid.set_equilibrium(1.0, 0.01 * rng.standard_normal((*shape, 3)))
    ib, (pos, target, centre) = fixed_body(fluid, sphere_template(5.0), (6.2, 5.9, 6.1), iterations=2)
    target.assign(rng.normal(scale=0.01, size=(ib.n_markers, 3)).astype(np.float32))
    fields = []
    for _ in range(3):
        ib.apply(pos, target, centre)
        fields.append(fluid.force.numpy().copy())
    assert np.abs(fields[0]).max() > 1e-4
    for field in fields[1:]:
        np.testing.assert_array_equal(field, fields[0])
