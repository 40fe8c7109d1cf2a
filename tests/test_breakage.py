"""Fibers that break (warpfib/breakage.py): the split keeps mass, momentum and angular momentum and
the fragments' surfaces tile the parent's; a cantilever breaks at the moment of its strength and
not below; slots are filled deterministically; a run resumes bit for bit across a break."""

import numpy as np
import pytest
import warp as wp
from fibers import EI, LENGTH, drive, fibers

from warpfib.bodies import RigidBodies, cylinder_inertia, quat_rotate, quat_rotate_inverse, segment_ranges
from warpfib.breakage import Breakage, child_slots
from warpfib.scene import Scene
from warpfib.scene.overrides import assign
from warpfib.simulation import Simulation

SETTLING = ["particles.rigid=false", "particles.bending_stiffness=200.0", "particles.segments=6"]


def settling(device, *assignments):
    """The CI settling cylinder, flexible, in 6 segments, that breaks (scenes/ci_settling.toml)."""
    text = open("scenes/ci_settling.toml").read()
    for value in [*SETTLING, *assignments]:
        text = assign(text, value)
    return Simulation(Scene.from_text(text), device)


def momenta(sim) -> tuple:
    """(mass, linear momentum, angular momentum about the origin) of the bodies held, float64."""
    s = sim.bodies.state()
    held = sim.segments.count.numpy() > 0
    mass = sim.bodies.constants.mass.numpy()[held]
    inertia = sim.bodies.constants.inertia.numpy()[held]
    x, q, v, w = (s[k][held] for k in ("position", "quat", "velocity", "omega"))
    spin = quat_rotate(q, inertia * quat_rotate_inverse(q, w))
    return mass.sum(), (mass[:, None] * v).sum(0), (mass[:, None] * np.cross(x, v) + spin).sum(0)


def world_edges(sim) -> list:
    """Per body held its centreline's edge points in the world frame."""
    s = sim.bodies.state()
    return [
        s["position"][b] + quat_rotate(np.broadcast_to(s["quat"][b], points.shape[:1] + (4,)), points)
        for b, points in enumerate(sim.fiber.fiber_edges())
        if len(points)
    ]


def test_child_slots_fill_the_slots_past_the_fibers_once_each():
    slots = child_slots(np.array([0, 3, 5]), np.array([3, 2, 4]))
    np.testing.assert_array_equal(slots, [-1, 3, 4, -1, 5, -1, 6, 7, 8])


@pytest.mark.parametrize("bend", ["planar", "twisted"])
def test_split_keeps_mass_momentum_and_angular_momentum_and_the_surface(device, bend):
    """A free, bent, moving and turning fiber of 6 segments cut at its most strained joint: mass,
    linear and angular momentum of the bodies (M X x V + I W summed) are kept to round-off
    (1e-12 of their scale), the fragments' centrelines are the parent's (1e-12 cells), each
    fragment's angles meet its own frame condition, and (planar bend) every marker is placed where
    it was, to float32 round-off: the fragments' markers tile the parent's surface."""
    sim = settling(device, "particles.break_strain=0.5", "contacts.enabled=false")
    rng = np.random.default_rng(3)
    angle = np.zeros((6, 2))
    angle[:6, 0] = [0.05, -0.02, 0.12, 0.02, -0.03, 0.06]
    rate = np.zeros((6, 2))
    rate[:6, 0] = rng.normal(scale=1e-3, size=6)
    if bend == "twisted":
        angle[:6, 1] = [0.03, 0.08, -0.04, 0.05, 0.01, -0.07]
        rate[:6, 1] = rng.normal(scale=1e-3, size=6)
    sim.fiber.rod_state.angle.assign(angle)
    sim.fiber.rod_state.rate.assign(rate)
    state = sim.bodies.state()
    state["velocity"][0] = [1e-3, -2e-3, 5e-4]
    state["omega"][0] = [2e-4, -1e-4, 3e-4]
    sim.bodies.from_state(state)
    sim.fiber.reshape()
    sim.stages["markers"].apply()
    before_markers = sim.markers.position.numpy().copy()
    before_edges = world_edges(sim)[0]
    before = momenta(sim)
    strain = sim.fiber.joint_strain()[0]
    joint = int(np.nanargmax(strain[1:-1])) + 1

    sim.breakage.record.strength.fill_(1e-6)
    sim.stages["breakage"].apply()
    counts = sim.segments.count.numpy()
    assert counts[0] == joint and counts.sum() == 6 and np.count_nonzero(counts) == 2
    events = sim.new_breaks()
    assert len(events) == 1 and events["joint"][0] == joint and events["parent"][0] == 0
    assert events["strain"][0] == pytest.approx(strain[joint], rel=1e-9)

    after = momenta(sim)
    scale = np.abs(before[2]).max()
    print(
        f"{bend}: mass {after[0] - before[0]:.1e}, momentum {np.abs(after[1] - before[1]).max():.1e}, "
        f"angular momentum {np.abs(after[2] - before[2]).max():.1e} of {scale:.1e}"
    )
    assert after[0] == pytest.approx(before[0], rel=1e-14)
    np.testing.assert_allclose(after[1], before[1], rtol=0, atol=1e-12 * np.abs(before[1]).max())
    np.testing.assert_allclose(after[2], before[2], rtol=0, atol=1e-12 * scale)
    edges = world_edges(sim)
    np.testing.assert_allclose(np.concatenate([edges[0], edges[1][1:]]), before_edges, rtol=0, atol=1e-12)
    rod = sim.fiber.rod
    frame, rows = rod.frame.numpy(), rod.solve_row.numpy()
    first = sim.segments.first.numpy()
    for b in np.flatnonzero(counts):
        c = counts[b]
        psi = sim.fiber.rod_state.angle.numpy()[first[b] : first[b] + c]
        np.testing.assert_allclose(frame[rows[c] : rows[c] + c] @ psi, 0.0, atol=1e-12)
    sim.stages["markers"].apply()
    moved = np.abs(sim.markers.position.numpy() - before_markers).max()
    print(f"{bend}: markers moved by at most {moved:.2e} cells")
    if bend == "planar":
        assert moved < 2e-5
    body = sim.markers.body.numpy()
    assert set(np.unique(body)) == set(np.flatnonzero(counts))


def cantilever(device, q, strength, n_s=10):
    """A clamped rod in vacuum (tests/fibers.py: l = 1, EI = 1, d = 0.05) under q per length along
    y, brought to rest, then one breakage stage: its segments per slot and the break events."""
    slots = n_s
    segments = segment_ranges([n_s], device, capacity=slots)
    rod = fibers(slots, n_s, clamped=True, mass=137.0, device=device, segments=segments)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (slots, 1))
    bodies = RigidBodies(np.zeros((slots, 3)), quat, 1.0, 1.0, motion="fixed", device=device)
    force = np.zeros((n_s, 3))  # a row a segment
    force[:, 1] = q * LENGTH / n_s
    drive(rod, force, 800, quat=bodies.quat32)
    inertia = cylinder_inertia(rod.geometry.masses.numpy(), 0.05, rod.geometry.lengths.numpy())
    clock = _Clock(device)
    breakage = Breakage(rod, bodies, rod.loads.gravity, [strength], 0.05, inertia, np.zeros((n_s + 1, 3)), [], clock)
    breakage.apply()
    return breakage.lengths(), breakage.events()


class _Clock:
    def __init__(self, device):
        self.array = wp.zeros(1, dtype=int, device=device)


def test_a_cantilever_breaks_at_the_moment_of_its_strength_and_not_below(device):
    """Uniform load q on a clamped rod of n_s = 10 (eps_b = 1e-4: q l^3 / EI = 0.01, small
    deflection, where the moment is the straight arm's to 1e-5): the clamp holds, so the most strained joint
    that can break is the first inner one, x = h, with M = q (l - h)^2 / 2: the rod breaks there
    when M passes the moment of its strength, 2 EI eps_b / d, within one segment of q l^2 / 2
    (the ratio of the two thresholds is (l / (l - h))^2 = 1.23). At 0.99 of that load it holds,
    at 1.01 it breaks at joint 1, leaving one segment at the clamp and a fragment of l - h."""
    n_s, d, strength = 10, 0.05, 1e-4
    h = LENGTH / n_s
    threshold = 2 * EI * strength / d * 2 / (LENGTH - h) ** 2  # q at which M(h) = 2 EI eps_b / d
    print(f"the rod's threshold q = {threshold:.4f}, the continuum's {4 * EI * strength / (d * LENGTH**2):.4f}")
    lengths, events = cantilever(device, 0.99 * threshold, strength, n_s)
    assert len(events) == 0 and lengths[0] == n_s
    lengths, events = cantilever(device, 1.01 * threshold, strength, n_s)
    assert len(events) == 1 and events["joint"][0] == 1
    assert lengths[0] == 1 and lengths[events["body"][0]] == n_s - 1
    assert events["strain"][0] == pytest.approx(1.01 * strength, rel=1e-4)


def test_a_run_resumes_bit_for_bit_across_a_break(device):
    """The settling rod breaks (eps_b = 1e-4, at step 34); a run resumed from the state of step 40
    goes on bit for bit with the uninterrupted one to step 70, every array of the state, and
    reports no break twice."""
    make = lambda: settling(device, "particles.break_strain=1e-4", "contacts.enabled=false")  # noqa: E731
    whole = make()
    whole.advance(40)
    checkpoint = whole.state()
    assert len(whole.new_breaks()) >= 1
    whole.advance(30)
    resumed = make()
    resumed.load_state(40, checkpoint)
    assert len(resumed.new_breaks()) == 0
    resumed.advance(30)
    a, b = whole.state(), resumed.state()
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    np.testing.assert_array_equal(whole.new_breaks(), resumed.new_breaks())
    print(f"breaks: {whole.breakage.events()}")


TANK_ROD = [
    "particles.rigid=false",
    "particles.bending_stiffness=2000.0",
    "particles.segments=4",
    "impeller.clearance=13",
]


def tank(device, *assignments):
    """The CI tank (scenes/ci_tank.toml: four d = 4 cylinders, l/d = 2, the impeller raised clear
    of the upper two), as rods of 4 segments."""
    text = open("scenes/ci_tank.toml").read()
    for value in [*TANK_ROD, *assignments]:
        text = assign(text, value)
    return Simulation(Scene.from_text(text), device)


def test_a_tank_that_could_break_but_does_not_steps_as_the_tank_without_the_key(device):
    """break_strain = 0.5, beyond any strain the tiny tank reaches: its bodies, bending and
    impeller step bit for bit as the scene without the key (the slots past the fibers empty)."""
    plain, able = tank(device), tank(device, "particles.break_strain=0.5")
    plain.advance(12)
    able.advance(12)
    assert able.breakage.events().size == 0
    a, b = plain.state(), able.state()
    assert set(a) < set(b)
    for key, value in a.items():
        held = b[key][: len(value)] if np.ndim(value) else b[key]  # per-body arrays: the fibers' slots
        np.testing.assert_array_equal(value, held, err_msg=key)


def test_tiny_tank_fibers_break_the_count_grows_and_the_length_is_kept(device):
    """The tiny tank's soft rods (EI = 200) with eps_b = 2e-4 (the upper two, nearest the
    impeller, reach 4e-4 by step 125 unbroken): fibers break, the bodies held grow in number,
    their segments always add up to the 16 of the four fibers, every body stays in the tank and
    the run stays finite."""
    sim = tank(device, "particles.bending_stiffness=200.0", "particles.break_strain=2e-4")
    counts = []
    for _ in range(4):
        sim.advance(25)
        row = sim.observables()
        sim.check_diverged()
        counts.append(int(row["fiber_count"]))
        assert row["body_segments"].sum() == 16 and row["length_distribution"] @ np.arange(5) == 16
        held = row["body_segments"] > 0
        assert np.all((row["position"][held] > 0) & (row["position"][held] < 16))
    events = sim.breakage.events()
    print(f"bodies held every 25 steps: {counts}; breaks: {events}")
    assert counts[-1] > 4 and counts == sorted(counts) and counts[-1] == 4 + len(events)


def channel(device, chi, *assignments):
    """The CI micro channel's clamped rod (scenes/ci_microchannel.toml) at chi, its walls in contact."""
    text = open("scenes/ci_microchannel.toml").read()
    for value in [f"groups.chi={chi}", "contacts.enabled=true", *assignments]:
        text = assign(text, value)
    return Simulation(Scene.from_text(text), device)


def clamp_strain(sim, steps, every=20) -> float:
    """The largest strain of the first inner joint over `steps` steps (read every `every`)."""
    largest = 0.0
    for _ in range(steps // every):
        sim.advance(every)
        largest = max(largest, float(sim.fiber.joint_strain()[0, 1]))
    return largest


def test_the_clamped_fiber_of_the_channel_breaks_above_a_chi_and_not_below(device):
    """The held flow bends the clamped rod the more, the larger chi (softer): with eps_b 1.2 times
    the first inner joint's largest strain at chi = 1e-3 over 300 steps (the rod still bending
    then), the rod holds at chi = 1e-3 and breaks at chi = 4e-3, at joint 1, its most strained. The
    fragment is then carried downstream by the flow, its centre in the channel, while the stub
    stays clamped, and nothing overlaps: the smallest contact gap stays above -0.5 cells."""
    strain = clamp_strain(channel(device, 1e-3), 300)
    breaking = f"particles.break_strain={1.2 * strain}"
    holds = channel(device, 1e-3, breaking)
    clamp_strain(holds, 300)
    assert holds.breakage.events().size == 0
    sim = channel(device, 4e-3, breaking)
    clamp_strain(sim, 300)
    events = sim.breakage.events()
    print(f"strain at chi = 1e-3: {strain:.3g}; breaks at chi = 4e-3: {events}")
    assert len(events) == 1 and events["joint"][0] == 1
    fragment, stub = int(events["body"][0]), 0
    start = sim.bodies.position[fragment].copy()
    clamp = sim.bodies.position[stub].copy()
    gaps = []
    for _ in range(10):
        sim.advance(20)
        gaps.append(sim.observables()["smallest_gap"])
        sim.check_diverged()
    x = sim.bodies.position
    print(f"fragment centre {start.round(2)} -> {x[fragment].round(2)}; smallest gaps {np.round(gaps, 3)}")
    assert x[fragment, 0] - start[0] > 0.1  # downstream, along +x
    assert 0.0 < x[fragment, 1] < 5.0 and 0.0 < x[fragment, 2] < 29.0
    np.testing.assert_array_equal(x[stub], clamp)
    assert min(gaps) > -0.5


def test_a_bed_settles_whole_fibers():
    """A bed of a scene that breaks is refused, naming the key: the tank that breaks starts from
    the bed of its fibers whole."""
    from warpfib.bed import bed_scene
    from warpfib.scene import SceneError

    text = assign(open("scenes/ci_tank.toml").read(), "particles.rigid=false")
    for value in ("particles.bending_stiffness=200.0", "particles.segments=4", "particles.break_strain=1e-3"):
        text = assign(text, value)
    with pytest.raises(SceneError, match="particles.break_strain"):
        bed_scene(Scene.from_text(text))


def test_a_run_stopped_after_a_break_resumes_to_the_same_files(tmp_path):
    """`warpfib run` of the breaking settling rod to step 40 (its break at step 34, a checkpoint
    at 40, as a Ctrl-C leaves it), then `warpfib resume` to 70: its series, every row and the
    break events, equal those of one run to 70."""
    import h5py

    from warpfib.run import resume, run

    text = open("scenes/ci_settling.toml").read()
    for value in [*SETTLING, "particles.break_strain=1e-4", "contacts.enabled=false", "output.interval=10"]:
        text = assign(text, value)
    text = assign(text, "output.checkpoint=20")
    scene = Scene.from_text(text, name="breaking")
    run(scene, "cpu", tmp_path / "whole", steps=70, progress=False)
    run(scene, "cpu", tmp_path / "parts", steps=40, progress=False)
    resume(tmp_path / "parts", "cpu", steps=70, progress=False)
    with h5py.File(tmp_path / "whole" / "series.h5") as a, h5py.File(tmp_path / "parts" / "series.h5") as b:
        assert list(a["breakage/events"]["step"]) == [34]
        np.testing.assert_array_equal(a["breakage/events"][:], b["breakage/events"][:])
        for key in a["series"]:
            np.testing.assert_array_equal(a["series"][key][()], b["series"][key][()], err_msg=key)
