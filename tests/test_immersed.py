"""Immersed-boundary coupling against analytic drag, no-slip and momentum balance."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from shapes import linear_shape

from warpfib.bodies import segment_ranges
from warpfib.fluid import Fluid, LatticeConfig
from warpfib.immersed import ImmersedBoundary, InternalMomentum
from warpfib.kernels import fixed_point
from warpfib.markers import cylinder_template, sphere_template

RETRACTION = 0.3  # markers sit 0.3 cells inside the surface (Breugem 2012)
SCENES = Path(__file__).resolve().parents[1] / "scenes"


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
    np.testing.assert_allclose(
        fluid.force.numpy().astype(np.float64).sum(axis=(0, 1, 2)), ib_force, rtol=1e-4, atol=1e-7
    )
    np.testing.assert_allclose(change, expected, rtol=1e-4, atol=1e-6)


def test_internal_momentum_of_uniform_and_rotating_fluid(device):
    """Fluid in rigid motion u = U + w x (x - c): the integral gives V U and I_f w (5 %)."""
    from warpfib.bodies import cylinder_inertia, quat_rotate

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


def corner_stencils(pos, shape, periodic):
    """Per marker its 8 trilinear corners: cell indices (x, y, z; -1 beyond a wall) and weights."""
    s = pos.astype(np.float64) - 0.5
    base = np.floor(s).astype(int)
    frac = s - base
    cells, weights = [], []
    for c in range(8):
        o = np.array([c & 1, (c >> 1) & 1, (c >> 2) & 1])
        idx = base + o
        inside = np.ones(len(pos), bool)
        for a in range(3):
            if periodic[a]:
                idx[:, a] %= shape[a]
            else:
                inside &= (idx[:, a] >= 0) & (idx[:, a] < shape[a])
        cells.append(np.where(inside[:, None], idx, -1))
        weights.append(np.prod(np.where(o, frac, 1.0 - frac), axis=1))
    return np.stack(cells, 1), np.stack(weights, 1)


def reference_forcing(fluid, pos, target, weight, segment_start, centre, iterations):
    """The direct forcing written out over the whole grid in float64 (numpy): u* and rho in
    every cell, then per iteration rho_m = I[rho] / I[1], u_m = I[u*] + I[f] / (2 rho_m),
    dF = 2 rho_m (U - u_m) spread with the same weights. Returns the field [x, y, z] and the
    segment loads: minus what the markers spread, torque from the (unwrapped) node positions."""
    shape, periodic = fluid.config.shape, fluid.config.periodic
    ustar, rho = fluid.velocity().astype(np.float64), fluid.density().astype(np.float64)
    cells, w = corner_stencils(pos, shape, periodic)
    nodes = np.floor(pos - 0.5)[:, None, :] + 0.5 + np.array([[c & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)])
    valid = cells[..., 0] >= 0
    w = np.where(valid, w, 0.0)
    ix = tuple(np.where(valid, cells[..., a], 0) for a in range(3))
    field = np.zeros((*shape, 3))
    total = np.zeros((len(pos), 3))
    rho_m = (w * rho[ix]).sum(1) / w.sum(1)
    for _ in range(iterations):
        u = (w[..., None] * ustar[ix]).sum(1) + (w[..., None] * field[ix]).sum(1) / (2.0 * rho_m[:, None])
        df = 2.0 * rho_m[:, None] * (target - u)
        total += df
        spread = np.zeros_like(field)
        np.add.at(spread, ix, w[..., None] * (weight[:, None] * df)[:, None, :])
        field += spread
    load = -w[..., None] * (weight[:, None] * total)[:, None, :]  # (marker, corner, 3)
    force = np.add.reduceat(load.sum(1), segment_start[:-1], axis=0)
    torque = np.add.reduceat(np.cross(nodes - centre, load).sum(1), segment_start[:-1], axis=0)
    return field, force, torque


def cylinder_near_wall(device):
    """A turned 3-segment cylinder whose lowest markers come within half a cell of a z wall (their
    stencils lose nodes there), in a compressed, moving fluid with a body force."""
    shape = (14, 12, 10)
    fluid = Fluid(
        LatticeConfig(shape, 0.8, faces={"z-": "wall", "z+": "wall"}, force_field=True, body_force=(1e-5, 0.0, -2e-6)),
        device,
    )
    rng = np.random.default_rng(7)
    fluid.set_equilibrium(1.2 + 0.05 * rng.standard_normal(shape), 0.01 * rng.standard_normal((*shape, 3)))
    cyl = cylinder_template(5.0, 9.0, n_segments=3)
    turn = np.array([[0.8, -0.6, 0.0], [0.6, 0.8, 0.0], [0.0, 0.0, 1.0]], np.float32)
    cyl = dataclasses.replace(cyl, positions=cyl.positions @ turn.T, normals=cyl.normals @ turn.T)
    ib, arrays = fixed_body(fluid, cyl, (7.1, 5.8, 2.4), iterations=2)
    arrays[1].assign(rng.normal(scale=0.01, size=(ib.n_markers, 3)).astype(np.float32))
    segment_start = np.concatenate([[0], np.cumsum(np.bincount(cyl.segment, minlength=cyl.n_segments))])
    return fluid, ib, arrays, segment_start


def test_node_list_forcing_matches_the_full_grid_formula(device):
    """The node-list forcing gives the force field and segment loads of the forcing written out
    over the whole grid (float64 numpy), to float32 round-off: density interpolated, two
    iterations, stencil nodes beyond a wall dropped."""
    fluid, ib, (pos, target, centre), segment_start = cylinder_near_wall(device)
    p = pos.numpy().astype(np.float64)
    field, force, torque = reference_forcing(
        fluid, p, target.numpy().astype(np.float64), ib.weight.numpy(), segment_start, centre.numpy()[0], iterations=2
    )
    assert (p[:, 2] < 0.5).any()  # some stencils reach beyond the wall
    ib.apply(pos, target, centre)
    got = fluid.force.numpy().transpose(2, 1, 0, 3)
    scale = np.abs(field).max()
    assert scale > 1e-3
    np.testing.assert_allclose(got, field, rtol=0, atol=2e-6 * scale)
    np.testing.assert_allclose(ib.segment_force.numpy(), force, rtol=0, atol=2e-6 * np.abs(force).max())
    np.testing.assert_allclose(ib.segment_torque.numpy(), torque, rtol=0, atol=2e-6 * np.abs(torque).max())


def test_a_load_range_takes_its_torque_about_the_body_it_belongs_to_now(device):
    """segment_body is read on the device each step: the middle range of a cylinder handed to a
    second body keeps its force (the same fixed-point sum) and takes its torque about that
    body's centre, T' = T + (X_0 - X_1) x F, to float32 round-off of the marker levers; the
    other ranges keep their loads exactly."""
    fluid, ib, (pos, target, centre), _ = cylinder_near_wall(device)
    ib.apply(pos, target, centre)
    force, torque = ib.segment_force.numpy().copy(), ib.segment_torque.numpy().copy()
    shift = np.array([1.5, -2.0, 0.7], np.float32)
    centres = wp.array(np.stack([centre.numpy()[0], centre.numpy()[0] + shift]), dtype=wp.vec3, device=device)
    ib.segment_body.assign(np.array([0, 1, 0], np.int32))
    ib.apply(pos, target, centres)
    assert np.array_equal(ib.segment_force.numpy(), force)
    moved = ib.segment_torque.numpy()
    assert np.array_equal(moved[[0, 2]], torque[[0, 2]])
    expected = torque[1] + np.cross(-shift.astype(np.float64), force[1])
    assert np.abs(expected - torque[1]).max() > 0.1 * np.abs(torque[1]).max()  # the shift matters
    # 1.4e-7 of |T'| measured on the CPU (`python3 -m pytest -q tests/test_immersed.py -k belongs_to_now`)
    np.testing.assert_allclose(moved[1], expected, rtol=0, atol=1e-6 * np.abs(expected).max())


def test_the_load_is_what_the_fluid_receives_next_to_a_wall(device):
    """Markers whose stencils lose nodes beyond a wall: the body's recorded force and torque are
    minus the force field's sum and its torque about the body centre, to float32 round-off (a
    load of each marker's whole dF would differ by the dropped share, 2 % here)."""
    fluid, ib, (pos, target, centre), _ = cylinder_near_wall(device)
    ib.apply(pos, target, centre)
    field = fluid.force.numpy().transpose(2, 1, 0, 3).astype(np.float64)
    shape = np.array(fluid.config.shape)
    lever = np.stack(np.meshgrid(*(np.arange(n) + 0.5 for n in shape), indexing="ij"), axis=-1) - centre.numpy()[0]
    lever[..., :2] -= shape[:2] * np.round(lever[..., :2] / shape[:2])  # x, y periodic: the nearest image
    received = field.sum(axis=(0, 1, 2)), np.cross(lever, field).sum(axis=(0, 1, 2))
    recorded = -ib.segment_force.numpy().astype(np.float64).sum(0), -ib.segment_torque.numpy().astype(np.float64).sum(0)
    for got, want in zip(recorded, received):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5 * np.abs(want).max())


def test_forcing_is_the_same_in_any_marker_order_and_after_moving(device):
    """Bit for bit: the force field does not depend on the order markers claim their nodes in
    (a permutation hands out other slots and sums in another order) nor on what an earlier step
    listed (its nodes are released); repeated steps repeat the field and the loads exactly."""
    fluid, ib, (pos, target, centre), _ = cylinder_near_wall(device)
    p, u = pos.numpy().copy(), target.numpy().copy()
    ib.apply(pos, target, centre)
    first = fluid.force.numpy().copy(), ib.segment_force.numpy().copy(), ib.segment_torque.numpy().copy()
    pos.assign(p + np.float32([2.3, 1.1, 3.0]))  # a step elsewhere, then back
    ib.apply(pos, target, centre)
    assert not np.array_equal(fluid.force.numpy(), first[0])
    pos.assign(p)
    ib.apply(pos, target, centre)
    for got, want in zip((fluid.force, ib.segment_force, ib.segment_torque), first):
        np.testing.assert_array_equal(got.numpy(), want)
    _, shuffled, (pos2, target2, centre2), _ = cylinder_near_wall(device)
    order = np.random.default_rng(11).permutation(len(p))
    pos2.assign(p[order])
    target2.assign(u[order])
    shuffled.weight.assign(ib.weight.numpy()[order])
    shuffled.apply(pos2, target2, centre2)
    np.testing.assert_array_equal(shuffled.fluid.force.numpy(), first[0])
    assert np.abs(first[0]).max() > 1e-3


@pytest.mark.parametrize("rho", [0.8, 1.3])
def test_forcing_reaches_the_target_in_a_compressed_fluid(device, rho):
    """Markers at node centres, one per node of a plane, each standing for one cell: after the
    forcing the velocity the collision sees there is the target velocity exactly. Without the
    density in dF = 2 rho (U - u) it would be U / rho (a slip of 23 % at rho = 1.3)."""
    shape = (6, 6, 6)
    fluid = Fluid(LatticeConfig(shape, 0.8, force_field=True), device)
    fluid.set_equilibrium(rho, (0.01, 0.0, -0.005))
    x, y = np.meshgrid(np.arange(6) + 0.5, np.arange(6) + 0.5, indexing="ij")
    pos = np.column_stack([x.ravel(), y.ravel(), np.full(36, 3.5)]).astype(np.float32)
    target = np.float32([0.02, -0.01, 0.0])
    ib = ImmersedBoundary(fluid, np.ones(36), [0, 36], [0])
    d = fluid.device
    ib.apply(
        wp.array(pos, dtype=wp.vec3, device=d),
        wp.array(np.tile(target, (36, 1)), dtype=wp.vec3, device=d),
        wp.zeros(1, dtype=wp.vec3, device=d),
    )
    u = fluid.velocity()[:, :, 3]
    np.testing.assert_allclose(u, np.broadcast_to(target, u.shape), atol=1e-6 * np.abs(target).max() + 1e-9)
    assert fluid.density()[:, :, 3] == pytest.approx(rho, rel=1e-5)


def test_node_capacity_overflow_is_reported(device):
    """A list too short for the stencils is an error at the next check, not a silent loss."""
    fluid = Fluid(LatticeConfig((12, 12, 12), 0.8, force_field=True), device)
    fluid.set_equilibrium()
    ib, arrays = fixed_body(fluid, sphere_template(5.0), (6.2, 5.9, 6.1), iterations=1)
    small = ImmersedBoundary(fluid, ib.weight.numpy(), [0, ib.n_markers], [0], node_capacity=50)
    ib.apply(*arrays)
    ib.check()
    assert ib.nodes > 50
    small.apply(*arrays)
    with pytest.raises(FloatingPointError, match="node capacity 50"):
        small.check()


def random_turn(rng, count):
    q = rng.normal(size=4)
    return np.tile(q / np.linalg.norm(q), (count, 1))


def test_shell_node_bound_holds_in_any_pose_and_any_bending():
    """shell_node_bound against the nodes actually listed, four random poses each (off the
    lattice): a straight cylinder (its bound as one piece), the same cylinder bent (delta w /
    d = 0.6; joined pieces, within the rigid bound, which `body_node_bound` gives them with a
    margin), its 8 pieces each turned at random about its own centre and set apart (what the
    parting paper beam may do: the bound of 8 pieces), a sphere. The bound holds, and where the
    case is the one it bounds (not the mild bend) it is within 4 x the most listed (measured
    2.3, 3.7, 2.3)."""
    from warpfib.bodies import quat_rotate
    from warpfib.immersed import shell_node_bound

    rng = np.random.default_rng(2)
    d, length, n_s = 6.0, 24.0, 8
    straight = cylinder_template(d, length, n_segments=n_s)
    offset, turn, _ = linear_shape(bow(d, length, n_s), length=length, diameter=d)
    segment_turn = turn[0][straight.segment]
    bent = quat_rotate(segment_turn, straight.positions - RETRACTION * straight.normals) + offset[0][straight.segment]
    sphere = sphere_template(d)

    def whole(body):
        return lambda: quat_rotate(random_turn(rng, len(body)), body) + 20.0 + rng.random(3)

    def scattered():  # each piece about its centre, the centres 12 cells apart on a 3 x 3 x 3 grid
        body = straight.positions - RETRACTION * straight.normals
        sites = 6.0 + 12.0 * np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3)
        sites = sites[rng.permutation(len(sites))[:n_s]] + rng.random((n_s, 3))
        out = np.empty_like(body)
        for s in range(n_s):
            piece = straight.segment == s
            centre = np.array([(s + 0.5) * length / n_s - 0.5 * length, 0.0, 0.0])
            out[piece] = quat_rotate(random_turn(rng, piece.sum()), body[piece] - centre) + sites[s]
        return out

    cases = [
        ("straight", whole(straight.positions - RETRACTION * straight.normals), ("cylinder", d, length, 1), True),
        ("bent", whole(bent), ("cylinder", d, length, 1), False),  # joined pieces: the rigid bound
        ("pieces apart", scattered, ("cylinder", d, length, n_s), True),
        ("sphere", whole(sphere.positions - RETRACTION * sphere.normals), ("sphere", d, d, 1), True),
    ]
    fluid = Fluid(LatticeConfig((40, 40, 40), 0.8, force_field=True), "cpu")
    for name, place, shape, worst in cases:
        bound = shell_node_bound(*shape, RETRACTION)
        most = 0
        for _ in range(4):
            pos = place()
            ib = ImmersedBoundary(fluid, np.ones(len(pos)), [0, len(pos)], [0])
            arrays = (pos, np.zeros_like(pos), np.zeros((1, 3)))
            ib.apply(*[wp.array(a.astype(np.float32), dtype=wp.vec3, device="cpu") for a in arrays])
            most = max(most, ib.nodes)
        print(f"{name}: at most {most} nodes listed, bound {bound} ({bound / most:.1f} x)")
        assert most <= bound
        assert bound < 4.0 * most or not worst


def test_a_beam_bent_past_a_slope_of_one_is_forced_as_with_ample_capacity(monkeypatch):
    """The d = 6 settling cylinder (n_s = 12, the relaxed linear beam) bowed by hand to edge
    slopes up to 1.7, five steps (two of them graph replays): its segments stay rigid copies of
    the template (the clipped turn is a unit quaternion), the node list holds every stencil node,
    and populations and segment loads equal, bit for bit, those of the same run given a node
    list of 8 nodes a marker; the run then stops for the beam's slope, not for the node list."""
    from warpfib import simulation
    from warpfib.scene import Scene
    from warpfib.markers import forcing_template
    from warpfib.simulation import Simulation

    text = (SCENES / "ci_settling.toml").read_text()
    text = text.replace("\nAr = 4.15 ", "\nAr = 4.15\nsigma = 0.5 ")
    scene = Scene.from_text(
        text.replace("\ngamma = 1.25", '\ngamma = 1.25\nrigid = false\nsegments = 12\nbending = "linear"'),
        name="bowed_beam",
    )
    p = scene.particles
    x = p.length * ((np.arange(p.segments) + 0.5) / p.segments - 0.5)
    bowed = np.stack([np.zeros_like(x), -3.0 * p.diameter * (2.0 * x / p.length) ** 2], axis=-1)

    def run():
        sim = Simulation(scene, "cpu")
        state = sim.state() | {"bending/deflection": bowed}
        sim.load_state(0, state)
        sim.advance(5)
        return sim

    sized = run()
    monkeypatch.setattr(simulation, "body_node_bound", lambda *args: 10**9)  # every marker's 8 nodes
    ample = run()
    steepest = np.abs(np.diff(sized.fiber.edges()[0, :, 2])).max() / (p.length / p.segments)
    print(
        f"steepest edge slope {steepest:.2f}; {sized.ib.nodes} nodes, capacity {sized.ib.node_capacity} "
        f"(ample {ample.ib.node_capacity})"
    )
    assert steepest > 1.5 and sized.ib.node_capacity < ample.ib.node_capacity
    template = forcing_template(p, scene.forcing.marker_spacing)
    placed = sized.markers.position.numpy()
    for s in range(p.segments):
        piece = template.segment == s
        shape = np.linalg.norm(template.positions[piece] - template.positions[piece][0], axis=1)
        np.testing.assert_allclose(np.linalg.norm(placed[piece] - placed[piece][0], axis=1), shape, atol=1e-4)
    sized.ib.check()
    assert sized.ib.nodes <= sized.ib.node_capacity
    np.testing.assert_array_equal(sized.fluid.populations.numpy(), ample.fluid.populations.numpy())
    for loads in ("segment_force", "segment_torque"):
        np.testing.assert_array_equal(getattr(sized.ib, loads).numpy(), getattr(ample.ib, loads).numpy())
    with pytest.raises(FloatingPointError, match=r"slope \|dw_e\|/dx1 reached 1"):
        sized.check_diverged()


def bow(d, length, n_s):
    """Nodal deflections (1, n_s, 2) of a one-sided bow, 0.6 d (2 x / l)^2 along x2: delta w / d = 0.6."""
    x = -0.5 * length + (np.arange(n_s) + 0.5) * length / n_s
    return np.stack([0.6 * d * (2.0 * x / length) ** 2, np.zeros(n_s)], axis=-1)[None]


def bent_body_moments(offset, turn, radius, length, step=0.2):
    """Volume and first moment (body frame) of a bent cylinder by fine sampling (numpy): the
    union of its segments' cylinders, a point belonging to the segment whose axial range it is
    nearest, capped at the body's two ends."""
    from warpfib.bodies import quat_rotate_inverse

    n_s = len(offset)
    h = length / n_s
    reach = 0.5 * length + radius + np.abs(offset).max() + 1.0
    axes = [np.arange(-reach, reach, step) + 0.5 * step] + [
        np.arange(-radius - 5.0, radius + 5.0, step) + 0.5 * step
    ] * 2
    y = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    best, inside = np.full(len(y), np.inf), np.zeros(len(y), bool)
    for s in range(n_s):
        p = quat_rotate_inverse(np.tile(turn[s], (len(y), 1)), y - offset[s])
        x_mid = -0.5 * length + (s + 0.5) * h
        excess = np.maximum(np.abs(p[:, 0] - x_mid) - 0.5 * h, 0.0)
        mine = excess < best
        ok = np.hypot(p[:, 1], p[:, 2]) < radius
        if s == 0:
            ok &= p[:, 0] > -0.5 * length
        if s == n_s - 1:
            ok &= p[:, 0] < 0.5 * length
        best = np.where(mine, excess, best)
        inside = np.where(mine, ok, inside)
    return inside.sum() * step**3, y[inside].sum(axis=0) * step**3


def test_internal_momentum_of_bodies_of_different_segment_ranges(device):
    """Two straight cylinders of 3 and 5 segments (lengths 9 and 15) in a uniform stream: as the
    union of their pieces they hold exactly the momentum of the whole cylinders (the same cells,
    fixed point), each body's segment rows (its range: 0-2, 3-7) add up to its own, and each
    piece holds its share, rho U V / pieces, within 10 % (the cells its ends and side cut:
    7.5 % at most, measured on the CPU)."""
    dev = wp.get_device(device)
    shape, velocity = (30, 20, 14), np.array([0.01, 0.002, -0.003])
    fluid = Fluid(LatticeConfig(shape, 0.8, force_field=True), device)
    fluid.set_equilibrium(1.0, np.broadcast_to(velocity, (*shape, 3)))
    counts, halves = [3, 5], [4.5, 7.5]
    turn = np.array([[0.0, 0.0, np.sin(0.2), np.cos(0.2)], [0.1, 0.0, np.sin(-0.4), 0.0]])
    turn /= np.linalg.norm(turn, axis=1, keepdims=True)
    pose = (
        wp.array([[9.3, 6.1, 7.2], [16.8, 13.4, 6.9]], dtype=wp.vec3, device=dev),
        wp.array(turn, dtype=wp.quat, device=dev),
    )
    straight = (
        wp.zeros(8, dtype=wp.vec3, device=dev),
        wp.array(np.tile([0.0, 0.0, 0.0, 1.0], (8, 1)), dtype=wp.quat, device=dev),
    )
    pieces = InternalMomentum(fluid, [2.0, 2.0], halves, [0, 0], segments=segment_ranges(counts, dev))
    whole = InternalMomentum(fluid, [2.0, 2.0], halves, [0, 0])
    pieces.measure(*pose, *straight)
    whole.measure(*pose)
    np.testing.assert_array_equal(pieces.linear.numpy(), whole.linear.numpy())
    np.testing.assert_array_equal(pieces.angular.numpy(), whole.angular.numpy())
    rows = pieces.segment_linear.numpy()
    assert rows.shape[0] == 8
    for b, own in enumerate((slice(0, 3), slice(3, 8))):
        np.testing.assert_array_equal(rows[own].sum(axis=0), pieces.linear.numpy()[b])
        share = velocity[0] * np.pi * 2.0**2 * 2.0 * halves[b] / counts[b]
        np.testing.assert_allclose(rows[own, 0] * fixed_point.RESOLUTION, share, rtol=0.1)


def test_internal_momentum_follows_the_bent_shape(device):
    """A bent fiber (one-sided bow, delta w / d = 0.6, centroid 1.1 cells off its centre) turning
    rigidly about its centre, in a fluid turning with it: the fluid inside has momentum
    I = rho omega x S (S the shape's first moment) and, the pattern being fixed in the body,
    the internal-momentum force omega x I. Measured over the bent shape that force is within
    1e-4 of the fiber's weight (tank groups Ar = 4.15, gamma = 1.25, tau = 0.75 at d = 6) of the
    value from the shape sampled finely; measured over the straight cylinder it is not."""
    from warpfib.bodies import quat_rotate

    d, length, n_s, tau = 6.0, 24.0, 8, 0.75
    shape = (36, 26, 14)
    centre, omega = np.array([18.2, 12.7, 7.1]), np.array([0.0, 0.0, 1e-3])
    fluid = Fluid(LatticeConfig(shape, tau, force_field=True), device)
    x = np.stack(np.meshgrid(*(np.arange(n) + 0.5 for n in shape), indexing="ij"), axis=-1)
    fluid.set_equilibrium(1.0, np.cross(omega, x - centre))
    offset, turn, _ = linear_shape(bow(d, length, n_s), device, length=length, diameter=d)
    volume, moment = bent_body_moments(offset[0], turn[0], d / 2, length)
    nu = (tau - 0.5) / 3.0
    weight = 1.25 * volume * 4.15 * nu**2 / (0.25 * d**3)  # m g, g from Ar = (gamma - 1) g d^3 / nu^2
    dev = fluid.device
    transforms = (
        wp.array(offset[0].astype(np.float32), dtype=wp.vec3, device=dev),
        wp.array(turn[0].astype(np.float32), dtype=wp.quat, device=dev),
    )
    bent = InternalMomentum(fluid, [d / 2], [length / 2], [0], segments=segment_ranges([n_s], dev))
    straight = InternalMomentum(fluid, [d / 2], [length / 2], [0])
    for angle in (0.3, 0.7):
        q = np.array([0.0, 0.0, np.sin(angle / 2), np.cos(angle / 2)])
        pose = wp.array([centre], dtype=wp.vec3, device=dev), wp.array([q], dtype=wp.quat, device=dev)
        exact = np.cross(omega, np.cross(omega, quat_rotate(q[None], moment[None])[0]))
        bent.measure(*pose, *transforms)
        straight.measure(*pose)
        errors = [np.linalg.norm(np.cross(omega, m.totals()[0][0]) - exact) / weight for m in (bent, straight)]
        print(f"angle {angle}: internal-momentum force error / weight: bent {errors[0]:.1e}, straight {errors[1]:.1e}")
        assert errors[0] < 1e-4 < errors[1]
        # the segments' rows split the body's linear momentum exactly (fixed point)
        np.testing.assert_array_equal(bent.segment_linear.numpy().sum(axis=0), bent.linear.numpy()[0])
    assert np.linalg.norm(moment) / volume > 1.0
