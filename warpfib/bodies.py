"""Rigid-body dynamics of all particles, advanced on the device (kernels/bodies.py, float64).

Quaternions are (x, y, z, w), unit, rotating the body frame into the world frame. Per body:
position, quaternion, velocity and angular velocity (both world frame), mass and the principal
moments of inertia (body axes are principal axes). Forces and torques come in from the caller
in the world frame; gravity and buoyancy are the caller's too (`net_gravity`).

One step of `RigidBodies.advance` (momenta p = m v, L = R diag(I) Rᵀ ω, kicks at mid-step):

    p_{k+1} = p_k + F Δt                  x_{k+1} = x_k + ½ (v_k + v_{k+1}) Δt
    L_{k+1} = L_k + τ Δt                  q_{k+1} = (ω̂* sin(|ω*|Δt/2), cos(|ω*|Δt/2)) ∘ q_k

with ω* the world angular velocity of L_k + τ Δt/2 at the half-way orientation
(ω̂* sin(|ω*|Δt/4), cos(|ω*|Δt/4)) ∘ q_k, and finally ω_{k+1} = R_{k+1} diag(I)⁻¹ R_{k+1}ᵀ L_{k+1}.

Why this rotation update: Euler's equations in the body frame, dL_b/dt = τ_b − Ω × L_b, say
that the gyroscopic term only turns L_b against the body's own turn, so between torque kicks L
is constant in the world frame. L therefore gets the kick τΔt and the body the exact
quaternion turn: |L| (torque-free: L itself) is kept to round-off, and the mid-step ω* makes the
step time-symmetric, so the kinetic energy error stays bounded, O((|ω|Δt)²), instead of
drifting. The translation update is exact for a constant force.

The state lives on the device so that a step needs no copy to or from the host; the
properties (position, quat, velocity, omega) copy it out when asked.
"""

import numpy as np
import warp as wp

from warpfib.kernels import bodies as kernels

MOTIONS = ("free", "fixed", "prescribed")  # the kernel's FREE, FIXED, PRESCRIBED
STATE = ("position", "quat", "velocity", "omega")
UNIT_QUAT_TOLERANCE = 1e-6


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


def pose(position: wp.array, quat: wp.array, velocity: wp.array, omega: wp.array) -> kernels.Pose:
    """Per-body float32 device arrays (vec3, quat xyzw, vec3, vec3; world frame) as one kernel argument."""
    p = kernels.Pose()
    p.position, p.quat, p.velocity, p.omega = position, quat, velocity, omega
    return p


def segment_ranges(counts, device=None, capacity=None) -> kernels.Segments:
    """The bodies' segment ranges (kernels/bodies.py `Segments`), counts[b] segments of body b
    after those of the bodies before it, on the device; capacity: body slots in all [len(counts)],
    those past the bodies empty (count 0, first at the end) for the bodies a break makes."""
    counts = np.asarray(counts, dtype=np.int32)
    if counts.ndim != 1 or np.any(counts < 1):
        raise ValueError(f"segment counts = {counts.tolist()} are not allowed; give each body an integer >= 1")
    n = len(counts)
    capacity = n if capacity is None else int(capacity)
    if capacity < n:
        raise ValueError(f"capacity = {capacity} is not allowed; give at least the {n} bodies")
    slots = np.zeros(capacity, dtype=np.int32)
    slots[:n] = counts
    first = np.cumsum(slots) - slots

    def upload(values):
        return wp.array(np.asarray(values, dtype=np.int32), dtype=wp.int32, device=device)

    segments = kernels.Segments()
    segments.first, segments.count, segments.template_count = upload(first), upload(slots), upload(slots)
    home = np.repeat(np.arange(n), counts)
    segments.body, segments.home = upload(home), upload(home)
    segments.index = upload(np.arange(len(home)) - first[home])
    return segments


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (…, 3) vectors by unit quaternions: v + 2w (u × v) + 2 u × (u × v)."""
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def quat_rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (…, 3) vectors by the conjugate (inverse) of unit quaternions: world -> body."""
    return quat_rotate(q * np.array([-1.0, -1.0, -1.0, 1.0]), v)


class RigidBodies:
    """Positions, orientations and velocities of n rigid bodies, and their update in time.

    motion, per body (or one string for all): "free" moves under the given force and torque;
    "fixed" never moves (velocity and angular velocity are zero); "prescribed" moves with the
    constant velocity and omega given here. Invalid input raises ValueError naming it.
    arrays, constants: the float64 state and the mass, inertia and motion on the device
    (kernels/bodies.py `State`, `Constants`; a break rewrites them: warpfib/breakage.py, while
    the host's mass, inertia and motion stay as built);
    position32, quat32, velocity32, omega32: float32 copies on the device, kept current by
    every step, for the marker placement; `pose` holds them as one kernel argument. clock: the
    run's Clock (warpfib/state.py), whose step count is the bodies' `time` between steps; None:
    their own time, the dt of `advance` summed.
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
        device=None,
        clock=None,
    ):
        position = _vectors(position, "position")
        n = len(position)
        self.n = n
        self.mass = _positive(mass, "mass", (n,))
        self.inertia = _positive(inertia, "inertia", (n, 3))
        self.motion = np.broadcast_to(np.asarray(motion, dtype=object), (n,)).copy()
        bad = sorted({str(m) for m in self.motion if m not in MOTIONS})
        if bad:
            raise ValueError(f"motion = {bad!r} is not allowed; choose one of {', '.join(MOTIONS)}")
        self.clock = clock
        self.device = d = wp.get_device(device)
        constants = self.constants = kernels.Constants()
        constants.motion = wp.array([MOTIONS.index(m) for m in self.motion], dtype=int, device=d)
        constants.mass = wp.array(self.mass, dtype=wp.float64, device=d)
        constants.inertia = wp.array(self.inertia, dtype=wp.vec3d, device=d)
        state = self.arrays = kernels.State()
        state.position, state.velocity, state.omega = (wp.zeros(n, dtype=wp.vec3d, device=d) for _ in range(3))
        state.quat = wp.zeros(n, dtype=wp.quatd, device=d)
        self.position32, self.velocity32, self.omega32 = (wp.zeros(n, dtype=wp.vec3, device=d) for _ in range(3))
        self.quat32 = wp.zeros(n, dtype=wp.quat, device=d)
        self.pose = pose(self.position32, self.quat32, self.velocity32, self.omega32)
        self._force = wp.zeros(n, dtype=wp.vec3d, device=d)  # loads given as host arrays
        self._torque = wp.zeros(n, dtype=wp.vec3d, device=d)
        self._unconverged = wp.zeros(1, dtype=int, device=d)
        still = self.motion == "fixed"
        velocity = np.zeros((n, 3)) if velocity is None else _vectors(velocity, "velocity", n)
        omega = np.zeros((n, 3)) if omega is None else _vectors(omega, "omega", n)
        velocity[still] = 0.0
        omega[still] = 0.0
        self.from_state({"time": 0.0, "position": position, "quat": quat, "velocity": velocity, "omega": omega})

    def __len__(self) -> int:
        return self.n

    @property
    def time(self) -> float:
        return self._time if self.clock is None else float(self.clock.step)

    # Copies, never views (on the CPU .numpy() shares the device array's memory).
    position = property(lambda self: self.arrays.position.numpy().copy(), doc="(n, 3) float64, world frame")
    quat = property(lambda self: self.arrays.quat.numpy().copy(), doc="(n, 4) xyzw float64")
    velocity = property(lambda self: self.arrays.velocity.numpy().copy(), doc="(n, 3) float64, world frame")
    omega = property(lambda self: self.arrays.omega.numpy().copy(), doc="(n, 3) float64, world frame")

    def state(self) -> dict:
        """Everything that evolves, as host copies (a checkpoint stores these arrays)."""
        return {"time": np.float64(self.time)} | {k: getattr(self.arrays, k).numpy().copy() for k in STATE}

    def from_state(self, state: dict):
        """Restore what `state()` returned (bit-identical); mass, inertia and motion stay."""
        n = self.n
        values = {
            "position": _vectors(state["position"], "position", n),
            "quat": _unit_quats(state["quat"], n),
            "velocity": _vectors(state["velocity"], "velocity", n),
            "omega": _vectors(state["omega"], "omega", n),
        }
        self._time = float(state["time"])
        for key, value in values.items():
            getattr(self.arrays, key).assign(value)
            getattr(self.pose, key).assign(value.astype(np.float32))

    def advance(self, force, torque, dt=1.0):
        """One step under world-frame force and torque: (n, 3) host arrays or float64 device
        arrays (vec3d, n) already in place; formulas in the module docstring."""
        n = self.n
        if not isinstance(force, wp.array):
            self._force.assign(_vectors(force, "force", n))
            force = self._force
        if not isinstance(torque, wp.array):
            self._torque.assign(_vectors(torque, "torque", n))
            torque = self._torque
        wp.launch(
            kernels.advance,
            n,
            [self.constants, force, torque, float(dt), self.arrays, self._unconverged, self.pose],
            device=self.device,
        )
        self._time += dt

    def unconverged_steps(self) -> int:
        """Body updates since the last call whose mid-step ω* iteration did not converge (|ω|Δt too large)."""
        count = int(self._unconverged.numpy()[0])
        self._unconverged.zero_()
        return count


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
