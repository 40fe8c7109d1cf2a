"""Rigid-body dynamics: exact rotation, conservation, uniform acceleration, modes, state, input checks."""

import numpy as np
import pytest

from warpfib.bodies import RigidBodies, cylinder_inertia, net_gravity, sphere_inertia


def hamilton(a, b):
    """Quaternion product a ∘ b of xyzw arrays, written out for the reference."""
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def rotation_matrix(q):
    x, y, z, w = q.T
    return np.stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(2, 0, 1)


def random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def quat_distance(a, b):
    """Distance of orientations: min |a ∓ b| (q and −q are the same turn)."""
    return np.minimum(np.linalg.norm(a - b, axis=1), np.linalg.norm(a + b, axis=1))


def momentum_and_energy(bodies):
    """World L = R diag(I) Rᵀ ω and E = ½ ω·L, computed here with matrices."""
    r = rotation_matrix(bodies.quat)
    body_omega = np.einsum("nji,nj->ni", r, bodies.omega)
    momentum = np.einsum("nij,nj->ni", r, bodies.inertia * body_omega)
    return momentum, 0.5 * np.sum(bodies.omega * momentum, axis=1)


def test_constant_omega_turns_exactly(device):
    # 1e4 steps at |ω|Δt = 1e-2 (100 rad in all) must match q(t) = e(ω t) ∘ q0 to 1e-5
    rng = np.random.default_rng(0)
    q0 = random_quats(rng, 3)
    omega = rng.normal(size=(3, 3))
    omega *= 1e-2 / np.linalg.norm(omega, axis=1, keepdims=True)
    # body 1 spins about its stable principal axis x3 (unequal inertia): ω stays constant too
    omega[1] = 1e-2 * rotation_matrix(q0)[1][:, 2]
    inertia = [[2.0, 2.0, 2.0], [1.0, 2.0, 3.0], [1.0, 2.0, 3.0]]
    bodies = RigidBodies(
        np.zeros((3, 3)), q0, 1.0, inertia, omega=omega, motion=["free", "free", "prescribed"], device=device
    )
    steps = 10_000
    zero = np.zeros((3, 3))
    for _ in range(steps):
        bodies.advance(zero, zero)
    angle = np.linalg.norm(omega, axis=1, keepdims=True) * steps
    axis = omega / np.linalg.norm(omega, axis=1, keepdims=True)
    turn = np.concatenate([axis * np.sin(0.5 * angle), np.cos(0.5 * angle)], axis=1)
    assert np.all(quat_distance(bodies.quat, hamilton(turn, q0)) < 1e-5)
    assert np.allclose(bodies.omega, omega, rtol=0, atol=1e-12)


def test_torque_free_asymmetric_body_keeps_momentum_and_energy(device):
    # I = (1, 2, 3), ω off the principal axes (one near the unstable middle axis), |ω|Δt = 1e-2,
    # 1e4 steps: |L| and E within 1e-4 relative; the world-frame L vector itself within 1e-9
    rng = np.random.default_rng(1)
    body_omega = np.array([[0.3, 1.0, 0.2], [1.0, 0.05, 0.02], [0.02, 1.0, 0.05], [0.5, 0.5, 0.7]])
    body_omega *= 1e-2 / np.linalg.norm(body_omega, axis=1, keepdims=True)
    inertia = np.array([[1.0, 2.0, 3.0]] * 4)
    q0 = random_quats(rng, 4)
    omega = np.einsum("nij,nj->ni", rotation_matrix(q0), body_omega)
    bodies = RigidBodies(np.zeros((4, 3)), q0, 1.0, inertia, omega=omega, device=device)
    momentum0, energy0 = momentum_and_energy(bodies)
    zero = np.zeros((4, 3))
    worst_norm = worst_energy = worst_vector = most_turned = 0.0
    for step in range(1, 10_001):
        bodies.advance(zero, zero)
        if step % 100 == 0:
            momentum, energy = momentum_and_energy(bodies)
            size = np.linalg.norm(momentum0, axis=1)
            worst_norm = max(worst_norm, np.max(np.abs(np.linalg.norm(momentum, axis=1) / size - 1.0)))
            worst_energy = max(worst_energy, np.max(np.abs(energy / energy0 - 1.0)))
            worst_vector = max(worst_vector, np.max(np.linalg.norm(momentum - momentum0, axis=1) / size))
            turned = np.einsum("nji,nj->ni", rotation_matrix(bodies.quat), bodies.omega) - body_omega
            most_turned = max(most_turned, np.min(np.linalg.norm(turned, axis=1)) / 1e-2)
    assert most_turned > 0.05  # every body's ω really wanders in its own frame (the test means something)
    assert worst_norm < 1e-4
    assert worst_energy < 1e-4
    assert worst_vector < 1e-9


def test_constant_force_gives_exact_uniform_acceleration(device):
    rng = np.random.default_rng(2)
    n, steps, dt = 4, 1000, 0.5
    x0, v0 = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 1e-2
    mass = rng.uniform(1.0, 5.0, n)
    force = rng.normal(size=(n, 3)) * 1e-3
    q0 = random_quats(rng, n)
    bodies = RigidBodies(x0, q0, mass, np.ones((n, 3)), velocity=v0, device=device)
    for _ in range(steps):
        bodies.advance(force, np.zeros((n, 3)), dt=dt)
    t = steps * dt
    a = force / mass[:, None]
    assert bodies.time == t
    assert np.allclose(bodies.velocity, v0 + a * t, rtol=1e-12, atol=1e-14)
    assert np.allclose(bodies.position, x0 + v0 * t + 0.5 * a * t**2, rtol=1e-12, atol=1e-12)
    assert np.all(quat_distance(bodies.quat, q0) < 1e-13) and np.all(bodies.omega == 0.0)


def test_fixed_bodies_never_move(device):
    rng = np.random.default_rng(3)
    x0, q0 = rng.normal(size=(3, 3)), random_quats(rng, 3)
    moving = np.full((3, 3), 1e-2)
    bodies = RigidBodies(
        x0, q0, 1.0, [1.0, 2.0, 3.0], velocity=moving, omega=moving, motion=["fixed", "free", "fixed"], device=device
    )
    for _ in range(100):
        bodies.advance(1e-3 * rng.normal(size=(3, 3)), 1e-3 * rng.normal(size=(3, 3)))
    fixed = [0, 2]
    assert np.array_equal(bodies.position[fixed], x0[fixed]) and np.array_equal(bodies.quat[fixed], q0[fixed])
    assert np.all(bodies.velocity[fixed] == 0.0) and np.all(bodies.omega[fixed] == 0.0)
    assert not np.allclose(bodies.position[1], x0[1]) and not np.allclose(bodies.quat[1], q0[1])


def test_prescribed_bodies_keep_their_velocities_under_loads(device):
    # constant v = (a, 0, 0) and ω = (0, 0, α) under loads: x = a T and a turn by α T about z, to
    # round-off; v and ω stay exactly as given
    a, alpha, steps = 1e-4, 1e-3, 1000
    velocity, omega = np.array([[a, 0.0, 0.0]]), np.array([[0.0, 0.0, alpha]])
    identity = [[0.0, 0.0, 0.0, 1.0]]
    bodies = RigidBodies(
        np.zeros((1, 3)), identity, 1.0, [1.0, 2.0, 3.0], velocity, omega, motion="prescribed", device=device
    )
    for _ in range(steps):
        bodies.advance(np.ones((1, 3)), np.ones((1, 3)))  # loads do not move prescribed bodies
    angle = alpha * steps
    assert np.allclose(bodies.position, [[a * steps, 0.0, 0.0]], rtol=1e-12, atol=1e-15)
    assert quat_distance(bodies.quat, np.array([[0.0, 0.0, np.sin(0.5 * angle), np.cos(0.5 * angle)]]))[0] < 1e-12
    assert np.array_equal(bodies.velocity, velocity) and np.array_equal(bodies.omega, omega)


def test_state_round_trip_is_bit_identical(device):
    rng = np.random.default_rng(4)
    n = 5
    loads = rng.normal(size=(100, 2, n, 3)) * 1e-3

    def make():
        return RigidBodies(
            np.arange(3 * n, dtype=float).reshape(n, 3),
            np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
            np.linspace(1.0, 2.0, n),
            cylinder_inertia(np.linspace(1.0, 2.0, n), 2.0, 8.0),
            omega=np.full((n, 3), 1e-2),
            motion=["free", "free", "fixed", "prescribed", "free"],
            device=device,
        )

    first = make()
    for force, torque in loads[:50]:
        first.advance(force, torque)
    saved = first.state()
    for force, torque in loads[50:]:
        first.advance(force, torque)
    second = make()
    second.from_state(saved)
    assert all(np.array_equal(value, second.state()[key]) for key, value in saved.items())
    for force, torque in loads[50:]:
        second.advance(force, torque)
    for key, value in first.state().items():
        assert np.array_equal(value, second.state()[key]), key


@pytest.mark.parametrize(
    "change, name",
    [
        ({"mass": [1.0, 0.0]}, "mass"),
        ({"mass": [1.0, -2.0]}, "mass"),
        ({"inertia": [[1.0, 1.0, 0.0], [1.0, 1.0, 1.0]]}, "inertia"),
        ({"quat": [[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.1, 1.0]]}, "quat"),
        ({"position": np.zeros((2, 2))}, "position"),
        ({"motion": ["free", "floating"]}, "motion"),
        ({"velocity": np.zeros((3, 3))}, "velocity"),
    ],
)
def test_bad_inputs_raise_naming_the_argument(change, name):
    arguments = {
        "position": np.zeros((2, 3)),
        "quat": [[0.0, 0.0, 0.0, 1.0]] * 2,
        "mass": [1.0, 1.0],
        "inertia": np.ones((2, 3)),
    }
    with pytest.raises(ValueError, match=name):
        RigidBodies(**{**arguments, **change})


def test_inertia_and_net_gravity_formulas():
    assert np.allclose(cylinder_inertia(2.0, 4.0, 12.0), [2.0 * 16 / 8, 2.0 * (16 / 16 + 144 / 12), 2.0 * (1 + 12)])
    assert np.allclose(sphere_inertia([1.0, 2.0], 2.0), [[0.4] * 3, [0.8] * 3])
    gravity = net_gravity([3.0, 1.0], [2.0, 2.0], (0.0, 0.0, -0.5))
    assert np.allclose(gravity, [[0.0, 0.0, -0.5], [0.0, 0.0, 0.5]])
