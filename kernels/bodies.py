"""Rigid-body update on the device: one thread a body, in float64 (formulas: warpfib/bodies.py).

float64 because a lattice body moves ~1e-4 cells a step at positions ~100 cells, where float32
would round each increment by several per cent.
"""

import warp as wp

FREE = wp.constant(0)
FIXED = wp.constant(1)
PRESCRIBED = wp.constant(2)


@wp.struct
class Pose:
    """The bodies' float32 pose and velocity, one row a body, as the marker, forcing,
    internal-momentum and contact kernels read them (the update keeps float64 state beside it)."""

    position: wp.array(dtype=wp.vec3)
    quat: wp.array(dtype=wp.quat)
    velocity: wp.array(dtype=wp.vec3)
    omega: wp.array(dtype=wp.vec3)


@wp.struct
class State:
    """The float64 state the update advances, one row a body (world frame)."""

    position: wp.array(dtype=wp.vec3d)
    quat: wp.array(dtype=wp.quatd)
    velocity: wp.array(dtype=wp.vec3d)
    omega: wp.array(dtype=wp.vec3d)


@wp.struct
class Constants:
    """What stays, one row a body: motion (FREE, FIXED, PRESCRIBED), mass, principal moments of inertia."""

    motion: wp.array(dtype=int)
    mass: wp.array(dtype=wp.float64)
    inertia: wp.array(dtype=wp.vec3d)


@wp.struct
class Segments:
    """The bodies as ranges of the run's segments (bending pieces; a rigid body is one):
    body b holds segments first[b] ... first[b] + count[b] - 1 of every per-segment array.

    Per body slot: first, count (0: a slot no body holds yet, which a break may fill) and
    template_count, the segments of the template the body was built with (0 for a slot a break
    fills). Per segment: body, the body that holds it now; home, the body it was built in, and
    index, its place in that body's template. A break (warpfib/breakage.py) splits a range and
    rewrites first, count and body; home, index and template_count never change."""

    first: wp.array(dtype=wp.int32)
    count: wp.array(dtype=wp.int32)
    template_count: wp.array(dtype=wp.int32)
    body: wp.array(dtype=wp.int32)
    home: wp.array(dtype=wp.int32)
    index: wp.array(dtype=wp.int32)


@wp.struct
class Cuts:
    """What a break changed this step, for the parts that follow a body's range (markers, load
    ranges, contacts, inside momentum, loads): per body slot the slot of the body cut off it
    (-1: none); every != 0: every held slot refreshes from its range instead (after a resume)."""

    child: wp.array(dtype=wp.int32)
    every: int


MIDPOINT_TOLERANCE = wp.constant(wp.float64(1e-8))  # relative change of ω* that ends the iteration
MIDPOINT_MAX_ITERATIONS = wp.constant(50)


@wp.func
def turn(theta: wp.vec3d):
    """Quaternion of a turn by |θ| about θ̂: (θ̂ sin(|θ|/2), cos(|θ|/2)), smooth at θ = 0."""
    a = wp.length(theta)
    s = wp.float64(0.5) - a * a / wp.float64(48.0)  # sin(a/2)/a; next term a^4/3840
    if a > wp.float64(1e-4):
        s = wp.sin(wp.float64(0.5) * a) / a
    return wp.quatd(theta[0] * s, theta[1] * s, theta[2] * s, wp.cos(wp.float64(0.5) * a))


@wp.func
def angular_momentum(q: wp.quatd, inertia: wp.vec3d, omega: wp.vec3d):
    """World L = R diag(I) Rᵀ ω."""
    return wp.quat_rotate(q, wp.cw_mul(inertia, wp.quat_rotate_inv(q, omega)))


@wp.func
def angular_velocity(q: wp.quatd, inertia: wp.vec3d, momentum: wp.vec3d):
    """World ω = R diag(I)⁻¹ Rᵀ L."""
    return wp.quat_rotate(q, wp.cw_div(wp.quat_rotate_inv(q, momentum), inertia))


@wp.func
def midpoint_omega(
    q: wp.quatd, inertia: wp.vec3d, momentum: wp.vec3d, dt: wp.float64, unconverged: wp.array(dtype=int)
):
    """ω* = ω(q*, L) at the half-way orientation q* = e(½Δt ω*) ∘ q, by fixed-point iteration.

    In q's body frame Ω* = Rᵀ ω* satisfies diag(I) Ω* = e(½Δt Ω*)ᵀ L_b. The iteration starts
    from Euler's equations half a step ahead and contracts by ~|ω|Δt a pass.
    """
    half = wp.float64(0.5) * dt
    lb = wp.quat_rotate_inv(q, momentum)
    w = wp.cw_div(lb, inertia)
    w = w + half * wp.cw_div(wp.cross(lb, w), inertia)
    done = int(0)
    for _ in range(MIDPOINT_MAX_ITERATIONS):
        if done == 0:
            updated = wp.cw_div(wp.quat_rotate_inv(turn(half * w), lb), inertia)
            change = updated - w
            scale = wp.max(wp.max(wp.abs(updated[0]), wp.abs(updated[1])), wp.abs(updated[2]))
            limit = MIDPOINT_TOLERANCE * scale
            if wp.abs(change[0]) <= limit and wp.abs(change[1]) <= limit and wp.abs(change[2]) <= limit:
                done = 1
            w = updated
    if done == 0:
        wp.atomic_add(unconverged, 0, 1)
    return wp.quat_rotate(q, w)


@wp.kernel(enable_backward=False)
def advance(
    constants: Constants,
    force: wp.array(dtype=wp.vec3d),
    torque: wp.array(dtype=wp.vec3d),
    dt: wp.float64,
    state: State,
    unconverged: wp.array(dtype=int),
    pose: Pose,
):
    """One step of every body: free bodies under force and torque, prescribed ones at their
    constant velocities, fixed ones not at all. Writes the float32 pose for the markers."""
    b = wp.tid()
    kind = constants.motion[b]
    x = state.position[b]
    q = state.quat[b]
    v = state.velocity[b]
    w = state.omega[b]
    if kind == FIXED:
        v = wp.vec3d()
        w = wp.vec3d()
    elif kind == PRESCRIBED:
        q = wp.normalize(turn(dt * w) * q)
        x = x + v * dt
    else:
        half = wp.float64(0.5)
        inertia = constants.inertia[b]
        v_new = v + force[b] * (dt / constants.mass[b])
        v_mid = half * (v + v_new)
        momentum = angular_momentum(q, inertia, w) + dt * torque[b]
        w_mid = midpoint_omega(q, inertia, momentum - half * dt * torque[b], dt, unconverged)
        q = wp.normalize(turn(dt * w_mid) * q)
        x = x + v_mid * dt
        v = v_new
        w = angular_velocity(q, inertia, momentum)
    state.position[b] = x
    state.quat[b] = q
    state.velocity[b] = v
    state.omega[b] = w
    pose.position[b] = wp.vec3(x)
    pose.quat[b] = wp.quat(q)
    pose.velocity[b] = wp.vec3(v)
    pose.omega[b] = wp.vec3(w)
