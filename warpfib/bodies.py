"""Rigid-body dynamics of all particles on the host, vectorized over bodies (numpy, float64).

Quaternions are (x, y, z, w) arrays, unit, rotating the body frame into the world frame. Per
body: position, quaternion, velocity and angular velocity (both world frame), mass and the
principal moments of inertia (body axes are principal axes). Forces and torques come in from
the caller in the world frame; gravity and buoyancy are the caller's too (`net_gravity`).

One step of `RigidBodies.advance` (momenta p = m v, L = R diag(I) Rᵀ ω, kicks at mid-step):

    p_{k+1} = p_k + F Δt                  x_{k+1} = x_k + ½ (v_k + v_{k+1}) Δt
    L_{k+1} = L_k + τ Δt                  q_{k+1} = (cos(|ω*|Δt/2), ω̂* sin(|ω*|Δt/2)) ∘ q_k

with ω* the world angular velocity of L_k + τ Δt/2 at the half-way orientation
(cos(|ω*|Δt/4), ω̂* sin(|ω*|Δt/4)) ∘ q_k, and finally ω_{k+1} = R_{k+1} diag(I)⁻¹ R_{k+1}ᵀ L_{k+1}.
"""

import warnings
from collections.abc import Callable

import numpy as np

MOTIONS = ("free", "fixed", "prescribed")
UNIT_QUAT_TOLERANCE = 1e-6
MIDPOINT_TOLERANCE = 1e-8  # a pass changing ω* less than this (relative) ends the iteration; the
# error left is smaller by the contraction factor, ~|ω|Δt
MIDPOINT_MAX_ITERATIONS = 50


def cylinder_inertia(mass, diameter, length) -> np.ndarray:
    """Principal moments (…, 3) of a solid cylinder with its axis along body x1 (paper §3.1):

    I11 = m d²/8,   I22 = I33 = m (d²/16 + ℓ²/12).
    """
    mass, d, length = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (mass, diameter, length)))
    axial = mass * d**2 / 8.0
    transverse = mass * (d**2 / 16.0 + length**2 / 12.0)
    return np.stack([axial, transverse, transverse], axis=-1)


def sphere_inertia(mass, diameter) -> np.ndarray:
    """Principal moments (…, 3) of a solid sphere: I = 2/5 m (d/2)² = m d²/10 about every axis."""
    moment = np.asarray(mass, dtype=np.float64) * np.asarray(diameter, dtype=np.float64) ** 2 / 10.0
    return np.repeat(moment[..., None], 3, axis=-1)


def net_gravity(mass, volume, g_vec, fluid_density=1.0) -> np.ndarray:
    """Gravity minus buoyancy per body, (m − ρ_f V) g, shape (n, 3)."""
    excess = np.asarray(mass, dtype=np.float64) - fluid_density * np.asarray(volume, dtype=np.float64)
    return np.atleast_1d(excess)[:, None] * np.asarray(g_vec, dtype=np.float64)[None, :]


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ∘ b of (…, 4) xyzw quaternions: (w_a u_b + w_b u_a + u_a × u_b, w_a w_b − u_a·u_b)."""
    ua, wa = a[..., :3], a[..., 3:]
    ub, wb = b[..., :3], b[..., 3:]
    u = wa * ub + wb * ua + _cross(ua, ub)
    w = wa * wb - np.sum(ua * ub, axis=-1, keepdims=True)
    return np.concatenate([u, w], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (…, 3) vectors by unit quaternions: v + 2w (u × v) + 2 u × (u × v)."""
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def quat_rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (…, 3) vectors by the conjugate (inverse) of unit quaternions: world -> body."""
    return quat_rotate(q * np.array([-1.0, -1.0, -1.0, 1.0]), v)


def quat_from_rotation_vector(rotation: np.ndarray) -> np.ndarray:
    """Quaternion of a turn by |θ| about θ̂ for (…, 3) rotation vectors θ: (θ̂ sin(|θ|/2), cos(|θ|/2)).

    θ̂ sin(|θ|/2) is written θ · ½ sinc(|θ|/2π), which is exact and smooth at θ = 0.
    """
    angle = np.linalg.norm(rotation, axis=-1, keepdims=True)
    u = rotation * 0.5 * np.sinc(angle / (2.0 * np.pi))
    return np.concatenate([u, np.cos(0.5 * angle)], axis=-1)


class RigidBodies:
    """Positions, orientations and velocities of n rigid bodies, and their update in time.

    motion, per body (or one string for all): "free" moves under the given force and torque;
    "fixed" never moves (velocity and angular velocity are zero); "prescribed" moves with the
    velocity and angular velocity of `prescribed(t) -> (velocity (n, 3), omega (n, 3))`
    (world frame; only prescribed bodies' rows are read) or, when `prescribed` is None, with
    the constant velocity and omega given here. Invalid input raises ValueError naming it.
    """

    def __init__(
        self,
        position,
        quat,
        mass,
        inertia,
        velocity=None,
        omega=None,
        motion="free",
        prescribed: Callable[[float], tuple] | None = None,
    ):
        self.position = _vectors(position, "position")
        n = len(self.position)
        self.mass = _positive(mass, "mass", (n,))
        self.inertia = _positive(inertia, "inertia", (n, 3))
        self.motion = np.broadcast_to(np.asarray(motion, dtype=object), (n,)).copy()
        bad = sorted({str(m) for m in self.motion if m not in MOTIONS})
        if bad:
            raise ValueError(f"motion = {bad!r} is not allowed; choose one of {', '.join(MOTIONS)}")
        if prescribed is not None and not callable(prescribed):
            raise ValueError("prescribed must be a callable t -> (velocity, omega) or None (constant velocities)")
        self.prescribed = prescribed
        self._fixed = self.motion == "fixed"
        self._prescribed = self.motion == "prescribed"
        self._free = self.motion == "free"
        self.from_state(
            {
                "time": 0.0,
                "position": self.position,
                "quat": quat,
                "velocity": np.zeros((n, 3)) if velocity is None else velocity,
                "omega": np.zeros((n, 3)) if omega is None else omega,
            }
        )
        self.velocity[self._fixed] = 0.0
        self.omega[self._fixed] = 0.0

    def __len__(self) -> int:
        return len(self.position)

    def state(self) -> dict:
        """Everything that evolves, as copies (a checkpoint stores these arrays)."""
        return {
            "time": np.float64(self.time),
            "position": self.position.copy(),
            "quat": self.quat.copy(),
            "velocity": self.velocity.copy(),
            "omega": self.omega.copy(),
        }

    def from_state(self, state: dict):
        """Restore what `state()` returned (bit-identical); mass, inertia and motion stay."""
        n = len(self.position)
        self.time = float(state["time"])
        self.position = _vectors(state["position"], "position", n)
        self.quat = _unit_quats(state["quat"], n)
        self.velocity = _vectors(state["velocity"], "velocity", n)
        self.omega = _vectors(state["omega"], "omega", n)

    def angular_momentum(self) -> np.ndarray:
        """World-frame L = R diag(I) Rᵀ ω, shape (n, 3)."""
        return quat_rotate(self.quat, self.inertia * quat_rotate_inverse(self.quat, self.omega))

    def advance(self, force, torque, dt=1.0):
        """One step under world-frame force and torque (n, 3); formulas in the module docstring.

        Why this rotation update: Euler's equations in the body frame, dL_b/dt = τ_b − Ω × L_b,
        say that the gyroscopic term only turns L_b against the body's own turn, so between
        torque kicks L is constant in the world frame. L therefore gets the kick τΔt and the
        body the exact quaternion turn: |L| (torque-free: L itself) is kept to round-off, and
        the mid-step ω* makes the step time-symmetric, so the kinetic energy error stays
        bounded, O((|ω|Δt)²), instead of drifting. The translation update is exact for a
        constant force.
        """
        n = len(self)
        force = _vectors(force, "force", n)
        torque = _vectors(torque, "torque", n)
        velocity_new = self.velocity + force / self.mass[:, None] * dt
        velocity_mid = 0.5 * (self.velocity + velocity_new)
        angular_momentum_new = self.angular_momentum() + dt * torque
        omega_mid = np.zeros((n, 3))
        free = self._free
        omega_mid[free] = _midpoint_omega(
            self.quat[free], self.inertia[free], (angular_momentum_new - 0.5 * dt * torque)[free], dt
        )
        if self._prescribed.any():
            # Sampling at mid-step turns a linearly ramped spin about a fixed axis exactly.
            velocity_mid, omega_mid = self._prescribe(self.time + 0.5 * dt, velocity_mid, omega_mid)
        quat_new = quat_multiply(quat_from_rotation_vector(dt * omega_mid), self.quat)
        quat_new /= np.linalg.norm(quat_new, axis=-1, keepdims=True)
        omega_new = _omega_of(quat_new, self.inertia, angular_momentum_new)
        if self._prescribed.any():
            velocity_new, omega_new = self._prescribe(self.time + dt, velocity_new, omega_new)

        moving = ~self._fixed[:, None]
        self.position = np.where(moving, self.position + velocity_mid * dt, self.position)
        self.quat = np.where(moving, quat_new, self.quat)
        self.velocity = np.where(moving, velocity_new, 0.0)
        self.omega = np.where(moving, omega_new, 0.0)
        self.time += dt

    def _prescribe(self, t, velocity, omega):
        """velocity and omega with the prescribed bodies' rows set to the prescription at time t."""
        if self.prescribed is None:
            given_velocity, given_omega = self.velocity, self.omega
        else:
            given_velocity, given_omega = self.prescribed(t)
            given_velocity = _vectors(given_velocity, "prescribed velocity", len(self))
            given_omega = _vectors(given_omega, "prescribed omega", len(self))
        rows = self._prescribed[:, None]
        return np.where(rows, given_velocity, velocity), np.where(rows, given_omega, omega)


def _omega_of(quat, inertia, angular_momentum) -> np.ndarray:
    """World angular velocity ω = R diag(I)⁻¹ Rᵀ L of orientations q and momenta L."""
    return quat_rotate(quat, quat_rotate_inverse(quat, angular_momentum) / inertia)


def _midpoint_omega(quat, inertia, angular_momentum, dt) -> np.ndarray:
    """ω* = ω(q*, L) at the half-way orientation q* = e(½Δt ω*) ∘ q_k, by fixed-point iteration.

    In q_k's body frame q* = q_k ∘ E with E = e(½Δt Ω*), Ω* = R_kᵀ ω*. E turns about Ω* itself,
    so Ω* is also the angular velocity in q*'s frame: diag(I) Ω* = Eᵀ L_b, L_b = R_kᵀ L. The
    iteration starts from Euler's equations half a step ahead, Ω_k + ½Δt diag(I)⁻¹ (L_b × Ω_k),
    and contracts by a factor of order |ω|Δt per pass (lattice bodies turn ≪ 0.1 rad a step).
    """
    momentum_body = quat_rotate_inverse(quat, angular_momentum)
    omega_body = momentum_body / inertia
    omega_body += 0.5 * dt * _cross(momentum_body, omega_body) / inertia
    for _ in range(MIDPOINT_MAX_ITERATIONS):
        half_turn = quat_from_rotation_vector(0.5 * dt * omega_body)
        updated = quat_rotate_inverse(half_turn, momentum_body) / inertia
        scale = np.max(np.abs(updated), axis=-1, keepdims=True)
        converged = np.all(np.abs(updated - omega_body) <= MIDPOINT_TOLERANCE * scale)
        omega_body = updated
        if converged:
            break
    else:
        warnings.warn(f"mid-step angular velocity not converged in {MIDPOINT_MAX_ITERATIONS} passes; |ω|Δt too large?")
    return quat_rotate(quat, omega_body)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis, component by component (twice as fast as np.cross at n ~ 400)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _vectors(value, name: str, n: int | None = None) -> np.ndarray:
    array = np.array(value, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3 or (n is not None and len(array) != n):
        want = "(n, 3)" if n is None else f"({n}, 3)"
        raise ValueError(f"{name} has shape {array.shape}; give an array of shape {want}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} has non-finite entries")
    return array


def _positive(value, name: str, shape: tuple) -> np.ndarray:
    """value broadcast to shape (one number serves all bodies), every entry finite and > 0."""
    try:
        array = np.broadcast_to(np.asarray(value, dtype=np.float64), shape).copy()
    except ValueError:
        raise ValueError(f"{name} has shape {np.shape(value)}; give one number or an array of shape {shape}") from None
    if not np.all(np.isfinite(array) & (array > 0.0)):
        raise ValueError(f"{name} must be finite and > 0 for every body; got {array.ravel()[:6]!r}")
    return array


def _unit_quats(value, n: int) -> np.ndarray:
    array = np.array(value, dtype=np.float64)
    if array.shape != (n, 4):
        raise ValueError(f"quat has shape {array.shape}; give an array of shape ({n}, 4), (x, y, z, w)")
    error = np.abs(np.linalg.norm(array, axis=-1) - 1.0)
    if not np.all(error <= UNIT_QUAT_TOLERANCE):
        raise ValueError(f"quat must be unit quaternions: ||q| - 1| <= {UNIT_QUAT_TOLERANCE}, worst {error.max():.3g}")
    return array
