"""The fiber models on the device (warpfib/fiber.py): the rod against the elastica and Euler–
Bernoulli modes in vacuum, against the linear beam at small loads; the loads of Eqs. 1–2; the
kinematics the markers take; whole settling and micro-channel runs; no host copy in a step."""

import functools
import traceback
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from fibers import EI, LENGTH, drive, fibers, identity_quats, set_state

from warpfib import coupling
from warpfib.beam import BeamOperator
from warpfib.bodies import pose, quat_rotate, quat_rotate_inverse, segment_ranges
from warpfib.fiber import RELAXATION, LinearBeamModel, RodModel
from warpfib.markers import MarkerSet, cylinder_template
from warpfib.scene import ContactSettings, Scene, SceneError
from warpfib.scene.overrides import assign
from warpfib.simulation import Simulation

SCENES = Path(__file__).resolve().parents[1] / "scenes"


# --- the elastica, by numpy shooting (no scipy) ---------------------------------------------


def rk4(f, y, s0, s1, steps):
    hs = (s1 - s0) / steps
    s = s0
    for _ in range(steps):
        k1 = f(s, y)
        k2 = f(s + hs / 2, y + hs / 2 * k1)
        k3 = f(s + hs / 2, y + hs / 2 * k2)
        k4 = f(s + hs, y + hs * k3)
        y, s = y + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4), s + hs
    return y


@functools.cache
def elastica_tip(q=0.0, point=0.0, at=LENGTH, steps=200, ramps=8):
    """Tip (x, y) of the inextensible cantilever clamped at the origin along x, dead loads along y:
    q per length over [0, l] and `point` at arc length `at`. theta'' = -V(s) cos(theta) / EI with
    V the load beyond s, theta(0) = 0, theta'(at) = 0 (straight beyond the point load), shot by
    the secant method on theta'(0), the load ramped up from a straight start."""
    slope = 0.0
    for r in range(1, ramps + 1):
        qr, pr = q * r / ramps, point * r / ramps

        def f(s, y, qr=qr, pr=0.0):  # pr: the point load, inside [0, at] only
            shear = qr * (LENGTH - s) + pr
            return np.array([y[1], -shear * np.cos(y[0]) / EI, np.cos(y[0]), np.sin(y[0])])

        def shoot(k, f=f, pr=pr):
            y = rk4(lambda s, y: f(s, y, pr=pr), np.array([0.0, k, 0.0, 0.0]), 0.0, at, steps)
            return rk4(f, y, at, LENGTH, 20) if at < LENGTH else y

        a, b = slope, slope + (0.5 * q * LENGTH**2 + point * at) / (EI * ramps)  # the last load's, one ramp up
        miss_a, miss_b = shoot(a)[1], shoot(b)[1]
        for _ in range(30):
            if abs(miss_b) < 1e-12 or miss_a == miss_b:
                break
            a, b, miss_a = b, b - miss_b * (b - a) / (miss_b - miss_a), miss_b
            miss_b = shoot(b)[1]
        slope = b
    return shoot(slope)[2:]


CASES = [("uniform", 1.0), ("uniform", 10.0), ("tip", 1.0), ("tip", 10.0)]


def cantilever_tips(n_s, device):
    """Steady tips of rods under CASES (qL^3/EI or PL^2/EI; the 'tip' load acts on the last
    segment's centre), their elastica tips, and the edge distances. m l = 137: the first mode
    turns 0.3 rad a step, which implicit Euler damps to rest within the run."""
    h = LENGTH / n_s
    force = np.zeros((len(CASES), n_s, 3))
    for b, (kind, load) in enumerate(CASES):
        if kind == "uniform":
            force[b, :, 1] = load * h
        else:
            force[b, -1, 1] = load
    rod = fibers(len(CASES), n_s, clamped=True, mass=137.0, device=device)
    drive(rod, force, 700)
    before = rod.edges()
    drive(rod, force, 100)
    edges = rod.edges()
    assert np.abs(edges - before).max() < 1e-10  # at rest
    tips = edges[:, -1, :2] + [0.5 * LENGTH, 0.0]
    exact = [
        elastica_tip(q=load) if kind == "uniform" else elastica_tip(point=load, at=LENGTH - h / 2)
        for kind, load in CASES
    ]
    return tips, np.array(exact), np.linalg.norm(np.diff(edges, axis=1), axis=-1)


def test_cantilever_bends_as_the_elastica_at_large_loads(device):
    """Tip within 1 % of l of the elastica up to qL^3/EI = PL^2/EI = 10 at n_s = 20 (measured
    0.15 %), converging at second order (error ratio 3.6 ... 4.4 from 10 to 20 to 40 segments),
    and inextensible: every edge distance is h to 1e-12."""
    errors = []
    for n_s in (10, 20, 40):
        tips, exact, distances = cantilever_tips(n_s, device)
        errors.append(np.linalg.norm(tips - exact, axis=-1) / LENGTH)
        assert np.abs(distances - LENGTH / n_s).max() < 1e-12
    errors = np.array(errors)
    print(f"tip error / l at n_s = 10, 20, 40 (uniform 1, 10, tip 1, 10): {np.array2string(errors, precision=5)}")
    assert errors[1].max() < 0.01, errors[1]
    assert exact[3, 0] < 0.5  # PL^2/EI = 10 bends far past small deflections
    ratio = errors[:-1] / errors[1:]
    assert np.all((ratio > 3.6) & (ratio < 4.4)), ratio


def test_small_loads_bend_the_rod_as_the_linear_beam(device):
    """Linear limit: a free rod's edges equal the linear beam's (BeamOperator) up to the rigid turn
    that the frames define differently, to 1e-5 at qL^3/EI = 1e-4 (nonlinear terms); so does dw.
    A clamped rod's tip differs from the linear beam's by O(h^2): the difference falls 3.5 ... 4.5
    times from 10 to 20 to 40 segments (both converge to the same Euler–Bernoulli cantilever)."""
    scale = 1e-4
    clamped_difference = []
    for n_s in (10, 20, 40):
        h = LENGTH / n_s
        free_beam, clamped_beam = BeamOperator(n_s, LENGTH, "free"), BeamOperator(n_s, LENGTH, "clamped")
        x = free_beam.nodes
        balanced = np.stack([np.cos(2 * np.pi * x), np.sin(2 * np.pi * x)], axis=-1)
        balanced -= x[:, None] * (x @ balanced) / (x @ x)  # no first moment (nor sum): nothing for the rigid body
        uniform = np.ones((n_s, 2)) * [1.0, 0.5]
        rods = {}
        for clamped, load in ((False, balanced), (True, uniform)):
            rod = fibers(1, n_s, clamped=clamped, mass=137.0, device=device)
            force = np.zeros((1, n_s, 3))
            force[0, :, 1:] = scale * load * h
            drive(rod, force, 600)
            rods[clamped] = rod.edges()[0, :, 1:] / scale
        linear = free_beam.edge_deflections(free_beam.deflect(balanced[None], EI))[0]
        difference = rods[False] - linear
        edge_x = np.linspace(-0.5, 0.5, n_s + 1)
        for k in range(2):  # the frames differ by a rigid turn
            difference[:, k] -= np.polyval(np.polyfit(edge_x, difference[:, k], 1), edge_x)
        assert np.abs(difference).max() < 1e-5 * np.abs(linear).max()
        tip = clamped_beam.edge_deflections(clamped_beam.deflect(uniform[None], EI))[0, -1]
        clamped_difference.append(np.abs(rods[True][-1] - tip).max() / np.abs(tip).max())
    ratio = np.array(clamped_difference[:-1]) / np.array(clamped_difference[1:])
    print(
        f"clamped rod tip vs linear beam at n_s = 10, 20, 40: {np.array2string(np.array(clamped_difference), precision=5)}"
    )
    assert np.all((ratio > 3.5) & (ratio < 4.5)), (clamped_difference, ratio)


def zero_crossings(signal):
    """Times (in steps) where a sampled signal crosses zero upwards, linearly interpolated."""
    k = np.flatnonzero((signal[:-1] < 0.0) & (signal[1:] >= 0.0))
    return k + signal[k] / (signal[k] - signal[k + 1])


def measured_frequency(rod, shape, signal, steps):
    """Angular frequency (per step) of a rod released from rest in `shape` (psi per segment)."""
    set_state(rod, angle=shape)
    force = np.zeros((1, rod.n_segments, 3))
    values = []
    for _ in range(steps):
        drive(rod, force, 1)
        values.append(signal(rod.edges()[0, :, 1]))
    crossings = zero_crossings(np.array(values))
    return 2.0 * np.pi / np.diff(crossings[1:]).mean()


@pytest.mark.parametrize(
    "clamped, mode, coefficient",
    [(True, 1, 3.5160), (False, 1, 22.373), (False, 2, 61.673)],
    ids=["cantilever", "free-free first", "free-free second"],
)
def test_vacuum_modes_are_euler_bernoulli(device, clamped, mode, coefficient):
    """Released from a bent rest, the rod (n_s = 20) vibrates at c sqrt(EI / (m l^4)), m the mass
    per length, within 2 % (measured 0.2 %, 0.4 %, 0.5 % low; the segments' turning inertia
    makes the rod a Rayleigh beam, a little slower than Euler–Bernoulli's at l/d = 20):
    c = 3.516 (cantilever), 22.37 and 61.67 (free–free, symmetric and antisymmetric: the
    mean-axis frame gets both right).
    The mass gives 0.02 rad a step, so implicit Euler's damping and phase error are small."""
    n_s = 20
    mass_per_length = (coefficient / 0.02) ** 2 * EI / LENGTH**4
    rod = fibers(1, n_s, clamped=clamped, mass=mass_per_length * LENGTH, device=device)
    x = LENGTH * ((np.arange(n_s) + 0.5) / n_s - 0.5)
    if clamped:
        s = x + 0.5 * LENGTH  # the slope of the uniformly loaded cantilever, close to the first mode
        psi, signal = 12 * s - 12 * s**2 + 4 * s**3, lambda w: w[-1]
    elif mode == 1:
        psi, signal = x.copy(), lambda w: w[n_s // 2] - 0.5 * (w[0] + w[-1])
    else:
        psi, signal = x**2, lambda w: w[-1] - w[0]
    frame = rod.rod.frame.numpy()[-n_s:]  # the frame of n_s segments, the last count's
    psi -= frame * (frame @ psi)  # on the frame condition
    shape = np.stack([1e-3 * psi / np.abs(psi).max(), np.zeros(n_s)], axis=-1)
    omega = measured_frequency(rod, shape, signal, 1600)
    print(f"{'clamped' if clamped else 'free'} mode {mode}: {omega / 0.02:.5f} of Euler-Bernoulli")
    assert omega / 0.02 == pytest.approx(1.0, rel=0.02)


def liquid_fiber_scene(diameter, lateral, tau, gamma, bending_stiffness, segments):
    """A free l/d = 4 rod, no gravity, along x in an all-periodic box 2 cells longer than it
    (its ends and their images 2 cells apart: the fluid sees a nearly endless cylinder)."""
    length = 4 * diameter
    box = (length + 2, lateral, lateral)
    text = f"""
[domain]
size = [{box[0]}, {box[1]}, {box[2]}]
faces = {{ x = "periodic", y = "periodic", z = "periodic" }}
[fluid]
tau = {tau}
[particles]
shape = "cylinder"
diameter = {diameter}
aspect = 4
gamma = {gamma}
rigid = false
segments = {segments}
bending = "rod"
bending_stiffness = {bending_stiffness}
[[particles.list]]
position = [{box[0] / 2}, {box[1] / 2}, {box[2] / 2}]
axis = [1.0, 0.0, 0.0]
[run]
steps = 450
"""
    return Scene.from_text(text, name="liquid_fiber")


def test_bending_frequency_in_liquid_is_the_added_mass_estimate(device):
    """A free-free rod (d = 8, l = 32, n_s = 16, gamma = 1.25) released from a small first-mode
    bend (dw = 0.05 d) in liquid at rest (tau = 0.6, 34 x 32 x 32 cells, 450 steps) vibrates at
    omega = 22.373 sqrt(EI / ((m + m_a) l^3)), m the rod's mass and m_a = k rho pi a^2 l its
    added mass: a cylinder's transverse added mass per length rho pi a^2 (a = d/2), times Stokes'
    k = 1 + 2 sqrt(2)/M, M = a sqrt(omega/nu), for the oscillating boundary layer (here 1.58).
    The fluid inside the rod, whose momentum the rod takes out segment by segment, must not add
    to the inertia: within 5 % (measured 2.6 % low; the segments' turning inertia alone makes the
    rod a little slower than Euler-Bernoulli). With the fluid inside counted the estimate would
    be sqrt((gamma + k) / (gamma + 1 + k)) = 0.86 of this one (the same run with the rod's
    takes_inside set False measured 0.834)."""
    d, n_s, tau, gamma, omega = 8, 16, 0.6, 1.25, 0.05
    length, area, nu = 4 * d, np.pi * (d / 2) ** 2, (tau - 0.5) / 3.0
    k = 1.0 + 2.0 * np.sqrt(2.0) / (0.5 * d * np.sqrt(omega / nu))
    stiffness = (omega / 22.373) ** 2 * (gamma + k) * area * length**4  # EI of the estimate omega
    sim = Simulation(liquid_fiber_scene(d, 32, tau, gamma, stiffness, n_s), device)
    x = length * ((np.arange(n_s) + 0.5) / n_s - 0.5)
    frame = sim.fiber.rod.frame.numpy()[-n_s:]  # the frame of n_s segments, the last count's
    psi = x - frame * (frame @ x)
    state = sim.state()
    state["bending/angle"] = np.stack([np.zeros(n_s), 0.05 * d / (np.abs(psi).max() * length / 4) * psi], axis=-1)
    sim.load_state(0, state)
    dw = []
    for _ in range(450):
        sim.advance(1)
        dw.append(sim.observables()["delta_w"][0, 1])
    sim.check_diverged()
    measured = 2.0 * np.pi / np.diff(zero_crossings(np.array(dw))).mean()
    counted_inside = np.sqrt((gamma + k) / (gamma + 1.0 + k))
    print(
        f"rod in liquid: omega {measured:.5f} = {measured / omega:.4f} of the added-mass estimate (k = {k:.3f}); "
        f"with the fluid inside counted the estimate would be {counted_inside:.3f} of it"
    )
    assert measured / omega == pytest.approx(1.0, abs=0.05)
    assert counted_inside < 0.95 - 0.05  # the tolerance tells the two apart


def test_substepped_rod_has_the_vacuum_modes_and_bends_under_its_contacts(device):
    """A rod in 4 sub-steps a step (a scene with contacts): released from a bent rest, the free-
    free first mode (n_s = 20, 0.02 rad a step) is Euler-Bernoulli's within 2 % (measured
    0.4 % low), as in whole steps; a stiff clamped rod pushed at its tip by a contact force
    through the sub-steps settles where `step` under the same force does, the elastica
    K psi = Q(psi) that no dt changes, to 1e-9 after 300 steps (measured: equal to round-off)."""
    n_s, coefficient = 20, 22.373
    mass = (coefficient / 0.02) ** 2 * EI / LENGTH**4 * LENGTH
    rod = fibers(1, n_s, clamped=False, mass=mass, substeps=4, device=device)
    x = LENGTH * ((np.arange(n_s) + 0.5) / n_s - 0.5)
    frame = rod.rod.frame.numpy()[-n_s:]  # the frame of n_s segments, the last count's
    psi = x - frame * (frame @ x)
    set_state(rod, angle=np.stack([1e-3 * psi / np.abs(psi).max(), np.zeros(n_s)], axis=-1))
    zero = wp.zeros(n_s, dtype=wp.vec3, device=device)
    quat = identity_quats(1, device)
    values = []
    for k in range(1600):
        rod.clock.fill_(k)
        rod.load(zero, quat)
        for _ in range(4):
            rod.substep(zero, quat)
        w = rod.edges()[0, :, 1]
        values.append(w[n_s // 2] - 0.5 * (w[0] + w[-1]))
    omega = 2.0 * np.pi / np.diff(zero_crossings(np.array(values))[1:]).mean()
    print(f"sub-stepped free mode 1: {omega / 0.02:.5f} of Euler-Bernoulli")
    assert omega / 0.02 == pytest.approx(1.0, rel=0.02)
    force = np.zeros((1, n_s, 3))
    force[0, -1, 2] = 0.5  # at the tip
    pushed = wp.array(force.reshape(-1, 3).astype(np.float32), dtype=wp.vec3, device=device)
    whole = fibers(1, n_s, clamped=True, mass=1.0, device=device)
    parts = fibers(1, n_s, clamped=True, mass=1.0, substeps=4, device=device)
    for k in range(300):
        whole.clock.fill_(k)
        parts.clock.fill_(k)
        whole.step(zero, pushed, quat)
        parts.load(zero, quat)
        for _ in range(4):
            parts.substep(pushed, quat)
    tips = [m.edges()[0, -1, 2] for m in (whole, parts)]
    print(
        f"clamped tip under a contact force: whole steps {tips[0]:.6f}, sub-steps differ by {abs(tips[1] / tips[0] - 1):.1e}"
    )
    assert tips[1] > 0.05 and abs(tips[1] - tips[0]) < 1e-9 * tips[0]


# --- fibers of different segment ranges -----------------------------------------------------


@pytest.mark.parametrize(
    "model, clamped",
    [(RodModel, False), (RodModel, True), (LinearBeamModel, False)],
    ids=["rod", "cantilever", "linear"],
)
def test_fibers_of_3_and_5_segments_bend_as_fibers_of_their_own(device, model, clamped):
    """One model of a 5-segment template (l = 10, m = 10: h and the segment mass exact) holding
    fibers of 3 and 5 segments (segment ranges 0-2, 3-7), under random forces, gravity and
    orientations for 12 steps in vacuum, bends each bit for bit as a model of that fiber alone
    (l = 6, m = 6 and l = 10, m = 10): its count's length, mass, line inertia and operators."""
    counts, h, segment_mass, steps = (3, 5), 2.0, 2.0, 12
    rng = np.random.default_rng(21)
    force = rng.normal(scale=0.05, size=(8, 3)).astype(np.float32)
    gravity = rng.normal(scale=0.01, size=(2, 3))
    quat = rng.normal(size=(2, 4))
    quat = (quat / np.linalg.norm(quat, axis=1, keepdims=True)).astype(np.float32)
    options = {"beta": 0.0, "marker_spacing": 0.5} if model is RodModel else {"paper": True}

    def make(n_s, grav, segments=None):
        n = len(grav)
        g = wp.array(grav, dtype=wp.vec3d, device=device)
        length, mass = n_s * h, n_s * segment_mass
        return model(
            n,
            n_s,
            length,
            1.0,
            mass,
            clamped,
            g,
            0.0,
            bending_stiffness=50.0,
            **options,
            device=device,
            segments=segments,
        )

    def run(fiber, rows, bodies):
        f = wp.array(force[rows], dtype=wp.vec3, device=device)
        q = wp.array(quat[bodies], dtype=wp.quat, device=device)
        for k in range(steps):
            fiber.clock.fill_(k)
            fiber.step(f, None, q)
        arrays = fiber._state_arrays().items()  # the per-segment ones
        state = {key: value.numpy() for key, value in arrays if value.shape[0] == fiber.geometry.end_edges}
        shape = fiber.shape
        segment = {k: getattr(shape, k).numpy() for k in ("offset", "quat", "velocity", "omega")}
        return state, segment, fiber.fiber_edges(), shape.capsule_radius.numpy()

    both = run(make(5, gravity, segment_ranges(counts, device)), slice(0, 8), slice(0, 2))
    for b, rows in enumerate((slice(0, 3), slice(3, 8))):
        alone = run(make(counts[b], gravity[b : b + 1]), rows, slice(b, b + 1))
        for key, value in alone[0].items():
            assert np.array_equal(both[0][key][rows], value), key
        for key, value in alone[1].items():
            assert np.array_equal(both[1][key][rows], value), key
        assert np.array_equal(both[2][b], alone[2][0])
        assert both[3][b] == alone[3][0]
    bent = both[2][1][:, 1:]
    assert np.abs(bent - bent.mean(axis=0)).max() > 1e-3  # the loads did bend it


# --- the loads and the linear beam ----------------------------------------------------------


@pytest.mark.parametrize("model", [LinearBeamModel, RodModel], ids=["linear", "rod"])
def test_loads_are_the_segment_forces_without_their_rigid_body_part(device, model):
    """Both models' body-frame loads of a free fiber: R^T F + R^T G / n - (m/n)(du/dt + dw/dt x x e1)
    with the accelerations of the instantaneous forces, du/dt = (sum R^T F + R^T G)/m and lateral
    dw/dt = tau / I_line, I_line = m l^2/12 (1 - 1/n^2): a numpy reference to 1e-6 of the forces
    (the device rotates by the bodies' float32 quaternions, unit to ~1e-7); they sum to zero and
    have no lateral first moment (1e-12). A clamped fiber's are R^T F + R^T G / n as they are."""
    n_bodies, n_s, mass = 5, 12, 3.0
    rng = np.random.default_rng(3)
    quat = rng.normal(size=(n_bodies, 4))
    quat = (quat / np.linalg.norm(quat, axis=1, keepdims=True)).astype(np.float32).astype(np.float64)
    force = rng.normal(size=(n_bodies, n_s, 3)).astype(np.float32).astype(np.float64)
    gravity = rng.normal(size=(n_bodies, 3))
    body = quat_rotate_inverse(quat[:, None, :], force)
    g = quat_rotate_inverse(quat, gravity)
    x = LENGTH * ((np.arange(n_s) + 0.5) / n_s - 0.5)
    inertia = mass * LENGTH**2 / 12.0 * (1.0 - 1.0 / n_s**2)
    for clamped in (False, True):
        fiber = fibers(n_bodies, n_s, clamped=clamped, mass=mass, model=model, device=device)
        fiber.loads.gravity.assign(gravity)
        drive(fiber, force, 1, quat=wp.array(quat, dtype=wp.quat, device=device))
        loads = fiber.loads.body.numpy().reshape(n_bodies, n_s, 3)
        expected = body + g[:, None, :] / n_s
        if not clamped:
            w2, w3 = -(x * body[..., 2]).sum(axis=1) / inertia, (x * body[..., 1]).sum(axis=1) / inertia
            turning = np.zeros_like(body)  # dw/dt x x e1
            turning[..., 1], turning[..., 2] = w3[:, None] * x, -w2[:, None] * x
            expected -= mass / n_s * ((body.sum(axis=1) + g)[:, None, :] / mass + turning)
            scale = np.abs(force).sum()
            assert np.abs(loads.sum(axis=1)).max() < 1e-12 * scale
            assert np.abs((x[None, :, None] * loads[..., 1:]).sum(axis=1)).max() < 1e-12 * scale
        np.testing.assert_allclose(loads, expected, rtol=0, atol=1e-6 * np.abs(force).max())


def test_linear_beam_relaxes_toward_the_operators_deflection(device):
    """Under fixed loads the device's linear beam is w_k = (1 - (1 - r)^k) w_qs with w_qs the
    BeamOperator deflection of the loads per length, to 1e-12 (free and clamped)."""
    n_s = 10
    rng = np.random.default_rng(5)
    force = rng.normal(size=(2, n_s, 3))
    for clamped in (False, True):
        beam = BeamOperator(n_s, LENGTH, "clamped" if clamped else "free")
        model = fibers(2, n_s, clamped=clamped, mass=1.0, model=LinearBeamModel, device=device)
        drive(model, force, 7)
        per_length = model.loads.body.numpy().reshape(2, n_s, 3)[..., 1:] / beam.segment_length
        expected = (1.0 - (1.0 - RELAXATION) ** 7) * beam.deflect(per_length, EI)
        np.testing.assert_allclose(model.deflection(), expected, rtol=0, atol=1e-12 * np.abs(expected).max())


def test_paper_beam_is_each_steps_quasistatic_deflection(device):
    """bending = "paper": no relaxation, no memory. Each step's nodal deflection is the
    BeamOperator deflection of that step's loads per length (paper Eqs. 3-4) to 1e-12, the
    first step as the tenth, after a change of loads too (free and clamped); a cantilever under
    q = 1e-3 per length has its tip at q l^4/(8 EI) within 1 % at n_s = 20 (Euler-Bernoulli,
    measured 0.25 % low, the operator's O(h^2)) and the segments turned by arcsin of the edge
    slopes (Fig. 3) to 1e-6 (float32 quaternions); nothing clipped."""
    n_s = 20
    rng = np.random.default_rng(11)
    first, second = 1e-4 * rng.normal(size=(2, 2, n_s, 3))
    for clamped in (False, True):
        beam = BeamOperator(n_s, LENGTH, "clamped" if clamped else "free")
        model = fibers(2, n_s, clamped=clamped, mass=1.0, model=LinearBeamModel, paper=True, device=device)
        for steps, force in ((1, first), (9, first), (1, second)):
            drive(model, force, steps)
            per_length = model.loads.body.numpy().reshape(2, n_s, 3)[..., 1:] / beam.segment_length
            expected = beam.deflect(per_length, EI)
            np.testing.assert_allclose(model.deflection(), expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    q = 1e-3
    model = fibers(1, n_s, clamped=True, mass=1.0, model=LinearBeamModel, paper=True, device=device)
    force = np.zeros((1, n_s, 3))
    force[..., 1] = q * LENGTH / n_s
    drive(model, force, 1)
    row = model.observables()
    tip = row["tip_deflection"][0, 0] * LENGTH / (q * LENGTH**4 / (8.0 * EI))
    print(f"paper beam cantilever tip at n_s = {n_s}: {tip:.5f} of q l^4/(8 EI)")
    assert tip == pytest.approx(1.0, rel=0.01)
    edges = model.edges()[0]
    sine = np.diff(edges[:, 1]) / (LENGTH / n_s)
    turn = 2.0 * np.arctan2(model.shape.quat.numpy()[:, 2], model.shape.quat.numpy()[:, 3])
    np.testing.assert_allclose(turn, np.arcsin(sine), rtol=0, atol=1e-6)
    assert row["clipped_slope_steps"] == 0


def test_paper_beam_clips_slopes_past_one_and_runs_on(device):
    """A free-free n_s = 20 beam bent far past a slope of 1 (edge slopes up to 1.26): "paper" clips the
    slopes, counts every such step in clipped_slope_steps (here all 6), warns and runs on, its
    segments turned by pi/2 at most by unit quaternions (rigidly); "linear" under the same loads stops at its first steep
    step with an error naming the remedies."""
    n_s = 20
    x = LENGTH * ((np.arange(n_s) + 0.5) / n_s - 0.5)
    force = np.zeros((1, n_s, 3))
    force[0, :, 1] = 100.0 * np.cos(2.0 * np.pi * x / LENGTH) * LENGTH / n_s  # balanced: no rigid-body part
    paper = fibers(1, n_s, clamped=False, mass=1.0, model=LinearBeamModel, paper=True, device=device)
    drive(paper, force, 6)
    paper.check()
    row = paper.observables()
    steepest = np.abs(np.diff(paper.edges()[0, :, 1]) / (LENGTH / n_s)).max()
    print(f"paper beam: steepest edge slope {steepest:.3g}, clipped steps {row['clipped_slope_steps']}")
    assert steepest > 1.2
    assert row["clipped_slope_steps"] == 6 and "clipped_slope_steps" in paper.warning()
    quat = paper.shape.quat.numpy()
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-6)  # turned, not stretched
    turn = 2.0 * np.arccos(np.clip(quat[:, 3], -1.0, 1.0))
    assert turn.max() <= 0.5 * np.pi + 1e-3 and turn.max() > 0.49 * np.pi
    linear = fibers(1, n_s, clamped=False, mass=1.0, model=LinearBeamModel, device=device)
    drive(linear, force, 200)
    with pytest.raises(FloatingPointError, match=r'slope \|dw_e\|/dx1 reached 1.*"paper"'):
        linear.check()


# --- kinematics -------------------------------------------------------------------------


def place(markers, rod, body_pose):
    markers.place(body_pose, rod.shape)
    return markers.position.numpy().astype(np.float64), markers.velocity.numpy().astype(np.float64)


@pytest.mark.parametrize("clamped", [False, True], ids=["free", "clamped"])
def test_marker_velocities_are_the_rate_of_the_bent_marker_positions(device, clamped):
    """A rod bent far (|psi| up to 1.2 rad, in both lateral directions) and moving (psi' random):
    the marker velocities the kernels give equal the central difference of the marker positions
    over psi -/+ psi' dt, to 2e-3 of the fastest (truncation (psi' dt)^2 ~ 1e-4, float32 positions);
    segment ends stay joined (1e-5 l) and a free rod's segment centres average to the body origin."""
    n_s, length, diameter = 8, 24.0, 6.0
    rng = np.random.default_rng(11)
    template = cylinder_template(diameter, length, n_segments=n_s)
    markers = MarkerSet([(template, 0)], device)
    zero3 = wp.zeros(1, dtype=wp.vec3, device=device)
    body_pose = pose(
        wp.array([[10.0, -3.0, 5.0]], dtype=wp.vec3, device=device), identity_quats(1, device), zero3, zero3
    )
    gravity = wp.zeros(1, dtype=wp.vec3d, device=device)
    rod = RodModel(
        1,
        n_s,
        length,
        diameter,
        100.0,
        clamped,
        gravity,
        0.0,
        bending_stiffness=1.0,
        beta=0.0,
        marker_spacing=0.5,
        device=device,
    )
    angle = np.cumsum(rng.uniform(-0.3, 0.3, (n_s, 2)), axis=0)
    angle[:, 0] += np.linspace(-1.6, 1.6, n_s)
    if not clamped:
        frame = rod.rod.frame.numpy()[-n_s:]  # the frame of n_s segments, the last count's
        angle -= frame[:, None] * (frame @ angle)
    rate = rng.normal(size=(n_s, 2))
    dt = 2e-3 / np.abs(rate).max()
    positions = []
    for sign in (-1.0, 1.0):
        set_state(rod, angle=angle + sign * dt * rate)
        positions.append(place(markers, rod, body_pose)[0])
    set_state(rod, angle=angle, rate=rate)
    _, velocity = place(markers, rod, body_pose)
    difference = (positions[1] - positions[0]) / (2.0 * dt)
    assert np.abs(angle).max() > 1.0
    assert np.abs(velocity - difference).max() < 2e-3 * np.abs(velocity).max()
    offset, quat = rod.shape.offset.numpy().astype(np.float64), rod.shape.quat.numpy().astype(np.float64)
    straight = length * ((np.arange(n_s) + 0.5) / n_s - 0.5)
    half = np.array([0.5 * length / n_s, 0.0, 0.0])
    centre = np.column_stack([straight, np.zeros((n_s, 2))])
    low, high = offset + quat_rotate(quat, centre - half), offset + quat_rotate(quat, centre + half)
    assert np.abs(high[:-1] - low[1:]).max() < 1e-5 * length
    if clamped:
        assert np.abs(low[0] - [-0.5 * length, 0.0, 0.0]).max() < 1e-5 * length
    else:
        assert np.abs(0.5 * (low + high).mean(axis=0)).max() < 1e-5 * length


# --- whole runs ---------------------------------------------------------------------------


def settling_scene(sigma, bending, diameter=6, steps=300):
    """ci_settling.toml flexible: sigma, n_s = l/2 cells, the bending model."""
    text = (SCENES / "ci_settling.toml").read_text()
    segments = 2 * diameter
    text = text.replace("\nAr = 4.15 ", f"\nAr = 4.15\nsigma = {sigma} ")
    text = text.replace(
        "\ngamma = 1.25", f'\ngamma = 1.25\nrigid = false\nsegments = {segments}\nbending = "{bending}"'
    )
    if diameter != 6:
        text = text.replace("diameter = 6\n", f"diameter = {diameter}\n")
        text = text.replace(
            "position = [18.0, 9.0, 27.0]", f"position = [{3 * diameter}.0, {1.5 * diameter}, {4.5 * diameter}]"
        )
    return Scene.from_text(text.replace("steps = 300 ", f"steps = {steps} "), name=f"settling_{bending}_sigma{sigma:g}")


def test_settling_deflection_is_the_linear_models_at_small_deflection(device):
    """d = 4 (n_s = 8) after 600 steps (3.1 viscous times d^2/nu, the loads changing by ~1 % per
    100 steps, slower than either model responds): at sigma = 5 and 50 the rod's and the paper
    beam's dw/d are within 1 % of the relaxed linear beam's in the same scene (measured rod 0.04 %
    and 0.18 %, paper 0.18 % and 0.27 %; no slope clipped); the rod's linearisation is the linear
    beam's for free fibers (test_small_loads_bend_the_rod_as_the_linear_beam)."""
    for sigma in (5.0, 50.0):
        dw = {}
        for bending in ("rod", "linear", "paper"):
            sim = Simulation(settling_scene(sigma, bending, diameter=4), device)
            sim.advance(600)
            sim.check_diverged()
            row = sim.observables()
            dw[bending] = row["delta_w"][0, 1]
            assert row.get("clipped_slope_steps", 0) == 0
        print(f"sigma = {sigma:g}: dw/d rod {dw['rod']:.6f}, linear {dw['linear']:.6f}, paper {dw['paper']:.6f}")
        assert dw["linear"] < 0.0
        assert dw["rod"] / dw["linear"] == pytest.approx(1.0, rel=0.01)
        assert dw["paper"] / dw["linear"] == pytest.approx(1.0, rel=0.01)


def test_soft_fiber_settles_stably_without_relaxation(device):
    """sigma = 0.5, the paper's softest, at d = 6 over 5000 steps: no non-finite value; the fiber
    bends far (|dw| > 0.5 d at the end, measured 0.56: it approaches its shape over thousands
    of steps, its own time scale); the step-to-step change of dw falls from 40 steps after
    step 100 to 40 after step 2500 and to the last 40 (measured 1.4e-4, 1.0e-4, 3.8e-5) and
    changes sign in no more than a quarter of the steps (a period-2 oscillation: in every step;
    measured: never)."""
    sim = Simulation(settling_scene(0.5, "rod"), device)
    windows = []
    for start in (100, 2500, 4960):
        sim.advance(start - sim.steps)
        dw = []
        for _ in range(40):
            sim.advance(1)
            dw.append(sim.observables()["delta_w"][0, 1])
        windows.append(np.diff(dw))
    sim.check_diverged()
    largest = [np.abs(change).max() for change in windows]
    alternating = [np.mean(np.sign(change[1:]) != np.sign(change[:-1])) for change in windows]
    print(
        f"sigma = 0.5: dw/d {dw[-1]:.4f} at step 5000; largest change per step {np.array2string(np.array(largest), precision=3)};"
        f" sign changes {alternating}"
    )
    assert sim.steps == 5000 and abs(dw[-1]) > 0.5
    assert largest[0] > largest[1] > largest[2], largest
    assert max(alternating) <= 0.25, windows


def test_micro_channel_at_the_largest_chi_runs_and_follows_the_flow(device):
    """chi = 0.1 (Fig. 7's largest) at d = 4, 600 steps: finite; so soft a fiber first moves with
    the flow (its relaxation time is thousands of steps): the tip goes downstream, never back,
    by 0.5 ... 2 times U t (measured 1.2); the clamped end stays on the wall (its edge at x1 = -l/2
    exactly) and the fiber is inextensible (edge distances h to 1e-12)."""
    text = (SCENES / "ci_microchannel.toml").read_text().replace("chi = 1e-3 ", "chi = 0.1 ")
    sim = Simulation(Scene.from_text(text), device)
    tips = []
    for _ in range(6):
        sim.advance(100)
        edges = sim.centerlines()[0]
        tips.append(quat_rotate(sim.bodies.quat[0], edges[-1] - edges[0])[0])
    sim.check_diverged()
    moved = tips[-1] / (sim.scene.flow.superficial_velocity * sim.steps)
    print(f"chi = 0.1: tip moved {moved:.3f} U t downstream in {sim.steps} steps")
    assert np.all(np.diff(tips) > 0.0), tips
    assert 0.5 < moved < 2.0
    np.testing.assert_array_equal(edges[0], [-0.5 * sim.particles.length, 0.0, 0.0])
    h = sim.particles.length / sim.n_segments
    assert np.abs(np.linalg.norm(np.diff(edges, axis=0), axis=-1) - h).max() < 1e-12 * h


def struck_fibers(sigma, device, steps=200):
    """scenes/ci_tank.toml's four flexible cylinders (d = 4, l = 8, n_s = 4, touching each other
    and the impeller) under an impeller whose blade tips turn at 0.134 cells a step (the
    paper's tank, 234 steps a revolution, ramped up over 6 steps), `steps` steps: the largest
    joint angle |psi_s - psi_s-1| of any fiber at any 4th step, the open-joint steps, the most
    backstops and the smallest contact gap of any output."""
    text = (SCENES / "ci_tank.toml").read_text()
    for assignment in (
        "particles.rigid=false",
        f"groups.sigma={sigma}",
        "impeller.ramp_steps=6",
        "impeller.steps_per_revolution=234",
        "output.interval=4",
    ):
        text = assign(text, assignment)
    sim = Simulation(Scene.from_text(text, name="struck_fibers"), device)
    assert sim.scene.impeller.tip_speed == pytest.approx(0.134, abs=5e-4)
    joint, backstops, gap = 0.0, 0, np.inf
    for _ in range(steps // 4):
        sim.advance(4)
        row = sim.observables()
        psi = sim.fiber.rod_state.angle.numpy().reshape(sim.particles.count, sim.n_segments, 2)
        joint = max(joint, np.linalg.norm(np.diff(psi, axis=1), axis=-1).max())
        backstops = max(backstops, sim.contacts.diagnostics().backstops)
        gap = min(gap, float(row["smallest_gap"]))
    sim.check_diverged()
    return joint, int(row["open_joint_steps"]), backstops, gap, sim.fiber.joint_limit


def test_fibers_struck_by_the_blade_bend_in_the_contact_substeps(device, monkeypatch):
    """The contacts bend the rod in each of the body's CONTACT_SUBSTEPS sub-steps. Fibers struck
    by the blade at the tank's tip speed 0.134: at sigma = 15 no joint opens (largest joint
    0.197 rad, limit 0.25) and no point needs the backstop, the deepest overlap shallower than
    the force reach (measured 0.62, the fibers' touching start); at sigma = 5 the strike
    bends the d = 4 fibers past the joint limit (0.43 rad): physics at that resolution, not the
    step, since twice the sub-steps bend them the same to 5 % (measured 2 %)."""
    law = ContactSettings()
    reach = float(np.hypot(law.delta_d, law.lam))
    joint, open_steps, backstops, gap, limit = struck_fibers(15, device)
    print(
        f"sigma = 15: largest joint {joint:.3f} rad (limit {limit:.3f}), open-joint steps {open_steps}, "
        f"backstops {backstops}, smallest gap {gap:.3f} (reach {reach:.3f})"
    )
    assert open_steps == 0 and joint < limit and backstops == 0 and gap > -reach
    soft = struck_fibers(5, device)[0]
    monkeypatch.setattr(coupling, "CONTACT_SUBSTEPS", 2 * coupling.CONTACT_SUBSTEPS)
    finer = struck_fibers(5, device)[0]
    print(f"sigma = 5: largest joint {soft:.3f} rad, {finer:.3f} with twice the sub-steps")
    assert soft > limit and soft == pytest.approx(finer, rel=0.05)


def test_rod_resumes_bit_identically_and_from_a_checkpoint_without_the_fluid_inside(device):
    """A settling rod (sigma = 5, d = 6) resumed at step 20 runs on bit for bit; from a checkpoint
    written before the rod measured the fluid inside and counted clips (no bending/inside*, four
    flags) it resumes, the first step without the inside's change: 5 steps on, its angles
    within 1 % of their largest (measured 0.15 %: 1.0e-6 against 6.9e-4 rad)."""
    whole = Simulation(settling_scene(5.0, "rod"), device)
    whole.advance(20)
    state = whole.state()
    older = {k: v for k, v in state.items() if not k.startswith("bending/inside")}
    older["bending/flags"] = state["bending/flags"][:4]
    resumed = {}
    for name, checkpoint in (("new", state), ("older", older)):
        resumed[name] = Simulation(settling_scene(5.0, "rod"), device)
        resumed[name].load_state(20, checkpoint)
        resumed[name].advance(5)
    whole.advance(5)
    angle = whole.fiber.rod_state.angle.numpy()
    np.testing.assert_array_equal(resumed["new"].fiber.rod_state.angle.numpy(), angle)
    difference = np.abs(resumed["older"].fiber.rod_state.angle.numpy() - angle).max()
    print(f"resumed from an older checkpoint: angles off by {difference:.1e} of {np.abs(angle).max():.1e} rad")
    assert 0.0 < difference < 0.01 * np.abs(angle).max()


def test_no_host_copy_in_the_bending_stage(device, monkeypatch):
    """10 steps of a flexible settling scene (contacts on) between outputs: no wp.array.numpy and
    no wp.copy to the host is called from the bending stage (warpfib/fiber.py, or the stages of
    warpfib/stages.py, the bending stage's among them)."""
    calls = []
    numpy, copy = wp.array.numpy, wp.copy

    def record(*args):
        calls.append(traceback.extract_stack())

    def counting_numpy(self):
        record()
        return numpy(self)

    def counting_copy(dest, src, *args, **kwargs):
        if not dest.device.is_cuda:  # to the host (on a CPU run: every copy)
            record()
        return copy(dest, src, *args, **kwargs)

    sim = Simulation(settling_scene(5.0, "rod"), device)
    sim.advance(2)
    monkeypatch.setattr(wp.array, "numpy", counting_numpy)
    monkeypatch.setattr(wp, "copy", counting_copy)
    sim.advance(10)
    monkeypatch.undo()
    stage = (str(Path("warpfib", "fiber.py")), str(Path("kernels", "fiber.py")), str(Path("warpfib", "stages.py")))
    bending = [c for c in calls if any(f.filename.endswith(stage) for f in c)]
    assert sim.steps == 12 and bending == []


def test_bending_key_chooses_the_model_and_names_itself_when_wrong():
    """particles.bending: "rod" by default, "linear" or "paper" on request, anything else (or on
    a rigid cylinder) one SceneError line naming the key and the allowed values."""
    assert settling_scene(5.0, "rod").particles.bending == "rod"
    assert settling_scene(5.0, "linear").particles.bending == "linear"
    paper = settling_scene(5.0, "paper")
    assert paper.particles.bending == "paper" and Simulation(paper, "cpu").fiber.paper
    text = settling_scene(5.0, "rod").text
    assert Scene.from_text(text.replace('bending = "rod"\n', "")).particles.bending == "rod"
    with pytest.raises(SceneError, match=r'particles.bending = "beam" is not allowed.*"rod", "linear", "paper"'):
        Scene.from_text(text.replace('bending = "rod"', 'bending = "beam"'))
    rigid = (SCENES / "ci_settling.toml").read_text().replace("\ngamma = 1.25", '\ngamma = 1.25\nbending = "rod"')
    with pytest.raises(SceneError, match="particles.bending given but particles.rigid = true"):
        Scene.from_text(rigid)
    assert Scene.load(SCENES / "ci_settling.toml").particles.bending is None
