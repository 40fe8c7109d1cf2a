"""The impeller: prescribed turn, its surface and bounding capsules, pumping, torque and power,
contact reactions, input.

scenes/ci_tank_single.toml: D = 12 in a closed 24^3 box at Re = 2. The runs print what they
assert (python -m pytest -q -s tests/test_impeller.py).
"""

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import warp as wp

from warpfib import units
from warpfib.bodies import pose
from warpfib.cli import main
from warpfib.contacts import Contacts
from warpfib.impeller import CAPSULE_MARGIN, Impeller, angular_speed, impeller_distance, impeller_markers, turned
from warpfib.markers import MarkerSet, sphere_template
from warpfib.scene import Scene
from warpfib.scene.overrides import assign
from warpfib.markers import RETRACTION
from warpfib.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
sys.path.insert(0, str(ROOT / "tools"))
from energy_budget import EnergyBudget  # noqa: E402  (a diagnostic of tools/tank_energy.py)

SINGLE = SCENES / "ci_tank_single.toml"


def single(*assignments) -> Scene:
    text = SINGLE.read_text()
    for assignment in assignments:
        text = assign(text, assignment)
    return Scene.from_text(text, name="single")


def turn_z(angle, vectors):
    c, s = math.cos(angle), math.sin(angle)
    return np.stack(
        [c * vectors[:, 0] - s * vectors[:, 1], s * vectors[:, 0] + c * vectors[:, 1], vectors[:, 2]], axis=1
    )


def test_the_angle_is_the_integral_of_the_ramped_speed():
    s = single("impeller.ramp_steps=300").impeller
    n, ramp = s.revolutions_per_step, s.ramp_steps
    t = np.linspace(0.0, 1000.0, 200001)
    omega = np.array([angular_speed(n, ramp, v) for v in t])
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (omega[1:] + omega[:-1]) * np.diff(t))])
    for step in (0, 150, 300, 1000):
        assert turned(n, ramp, step) == pytest.approx(integral[np.searchsorted(t, step)], rel=1e-8, abs=1e-12)
    assert angular_speed(n, ramp, 150) == pytest.approx(0.5 * 2.0 * math.pi / 720.0)
    assert angular_speed(n, ramp, 5000) == pytest.approx(2.0 * math.pi / 720.0)


def test_markers_follow_the_prescribed_angle_and_rigid_rotation(device):
    """Through the ramp, after it, and a million steps on (the angle is not accumulated in float32)."""
    scene = single("impeller.ramp_steps=300")
    s = scene.impeller
    impeller = Impeller(s, scene.forcing.marker_spacing, RETRACTION, device, history=10)
    markers = impeller_markers(s, scene.forcing.marker_spacing)
    body = markers.positions - RETRACTION * markers.normals
    centre, n, ramp = np.asarray(s.centre), s.revolutions_per_step, s.ramp_steps
    for step in (0, 120, 300, 1000, 1_000_037):
        impeller.clock.fill_(step)
        impeller.place()
        angle, omega = turned(n, ramp, step), angular_speed(n, ramp, step)
        position = centre + turn_z(angle, body)
        assert np.abs(impeller.position.numpy() - position).max() < 5e-5
        assert np.abs(impeller.normal.numpy() - turn_z(angle, markers.normals)).max() < 1e-6
        r = position - centre
        velocity = omega * np.stack([-r[:, 1], r[:, 0], np.zeros(len(r))], axis=1)
        assert np.abs(impeller.velocity.numpy() - velocity).max() < 1e-7


def test_markers_cover_the_surface_of_blades_hub_and_shaft():
    """Every marker lies on the surface of the union with its normal pointing out of it, and a
    blade's faces carry the blade's area."""
    s = single().impeller
    m = impeller_markers(s, 0.5)
    frame = m.positions
    assert (impeller_distance(s, frame - 1e-3 * m.normals) < 0.0).all()
    assert (impeller_distance(s, frame + 1e-3 * m.normals) > 0.0).all()
    assert np.allclose(np.linalg.norm(m.normals, axis=1), 1.0)
    # blade 0 lies along +x: its front and back faces outside the hub, (D/2 - hub radius) x W each
    front = (frame[:, 0] > 0.5 * s.hub_diameter + 0.5) & (
        np.abs(m.normals - [0.0, math.sqrt(0.5), -math.sqrt(0.5)]) < 1e-9
    ).all(axis=1)
    assert m.areas[front].sum() == pytest.approx(
        (0.5 * s.diameter - 0.5 * s.hub_diameter - 0.5) * s.blade_width, rel=0.03
    )


def segment_distance(points, a, b) -> np.ndarray:
    """(m, k) distances of points (m, 3) from the segments a-b (k, 3)."""
    ab = b - a
    t = np.einsum("mkc,kc->mk", points[:, None, :] - a, ab) / np.maximum(np.einsum("kc,kc->k", ab, ab), 1e-30)
    foot = a + np.clip(t, 0.0, 1.0)[..., None] * ab
    return np.linalg.norm(points[:, None, :] - foot, axis=-1)


@pytest.mark.parametrize("scene_file", ["ci_tank_single.toml", "tank_single.toml"])
def test_the_bounding_capsules_enclose_every_marker_at_every_angle(scene_file, device):
    """The capsules placed with the markers (hub, shaft, the blades' chord pieces) hold every
    true-surface point at least CAPSULE_MARGIN / 2 inside their union, through the ramp and a
    million steps on, at D = 12 and at the paper's D = 170."""
    scene = Scene.from_text((SCENES / scene_file).read_text(), name="capsules")
    impeller = Impeller(scene.impeller, scene.forcing.marker_spacing, RETRACTION, device, history=1)
    worst = -np.inf
    for step in (0, 37, scene.impeller.ramp_steps, 1001, 1_000_037):
        impeller.clock.fill_(step)
        impeller.place()
        caps = impeller.capsules.numpy()
        surface = impeller.position.numpy() + RETRACTION * impeller.normal.numpy()
        depth = (segment_distance(surface.astype(np.float64), caps["a"], caps["b"]) - caps["radius"]).min(axis=1)
        worst = max(worst, float(depth.max()))
    print(
        f"{impeller.capsules.shape[0]} capsules, {impeller.count} markers: the outermost lies {-worst:.4f} cells inside"
    )
    assert worst <= -0.5 * CAPSULE_MARGIN


def single_capsule(settings, spacing) -> list:
    """One capsule about the axis enclosing the whole impeller (world frame): from its lowest to
    its highest point, as wide as its farthest point from the axis."""
    p = impeller_markers(settings, spacing).positions
    cx, cy, cz = settings.centre
    low, high = p[:, 2].min() - CAPSULE_MARGIN, p[:, 2].max() + CAPSULE_MARGIN
    return [((cx, cy, cz + low), (cx, cy, cz + high), float(np.hypot(p[:, 0], p[:, 1]).max()) + CAPSULE_MARGIN)]


class StirredSpheres:
    """Fixed spheres (diameter 2) at `centres` around the turning impeller of `scene`, and two
    Contacts on them: the impeller's own capsules (`parts`) and one enclosing capsule (`single`)."""

    def __init__(self, scene, centres, device, stride=1):
        s, spacing = scene.impeller, scene.forcing.marker_spacing
        self.impeller = impeller = Impeller(s, spacing, RETRACTION, device, history=1)
        template = sphere_template(2.0, spacing)
        self.markers = MarkerSet([(template, b) for b in range(len(centres))], device)
        n = len(centres)
        self.pos = wp.array(np.asarray(centres, np.float32), dtype=wp.vec3, device=device)
        self.quat = wp.array(np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)).astype(np.float32), dtype=wp.quat, device=device)
        still = wp.zeros(n, dtype=wp.vec3, device=device)
        self.pose = pose(self.pos, self.quat, still, still)
        self.markers.place(self.pose)
        tip = angular_speed(s.revolutions_per_step, s.ramp_steps, 10**9) * float(
            np.hypot(*impeller_markers(s, spacing).positions[:, :2].T).max()
        )
        obstacle = impeller.obstacle()
        options = {"obstacle_speed": 1.01 * stride * tip, "segment_start": None}
        self.parts = Contacts(self.markers, scene.domain.shape, (False,) * 3, RETRACTION, obstacle=obstacle, **options)
        obstacle = dataclasses.replace(obstacle, capsules=single_capsule(s, spacing))
        self.single = Contacts(self.markers, scene.domain.shape, (False,) * 3, RETRACTION, obstacle=obstacle, **options)

    def evaluate(self, step):
        self.impeller.clock.fill_(step)
        self.impeller.place()
        for contacts in (self.parts, self.single):
            contacts.compute(self.pose)


def test_per_part_capsules_give_the_single_capsules_loads_and_pairs_bit_for_bit(device):
    """Spheres just clear of the blade tips' path, under the hub, beside the shaft, and a pair
    of spheres by themselves, over 40 evaluations two steps apart (the search schedule on): with
    the impeller's own capsules or one about its axis, the loads on every marker, the range
    sums, the pairs and the diagnostics are the same bits (the capsules only leave out points
    that no impeller marker can reach; here the blade capsules' rounded ends, which reach past
    the tips, list a few more of the spheres at the tips, and fewer of the one by the shaft)."""
    scene = single("impeller.ramp_steps=0")
    cx, cy, cz = scene.impeller.centre
    tip = 0.5 * scene.impeller.diameter + 1.4  # the blade corners pass 0.14 cells from these spheres
    around = [(cx + tip * math.cos(a), cy + tip * math.sin(a), cz) for a in np.radians([20.0, 115.0, 200.0, 290.0])]
    others = [
        (cx, cy, cz - 0.5 * scene.impeller.hub_height - 1.5),
        (cx + 3.0, cy, cz + 5.0),
        (4.0, 4.0, 20.0),
        (4.0, 6.3, 20.0),
    ]
    stirred = StirredSpheres(scene, around + others, device, stride=2)
    listed, obstacle_pairs, force = np.zeros(2, np.int64), 0, 0.0
    for step in range(0, 80, 2):
        stirred.evaluate(step)
        parts, one = stirred.parts, stirred.single
        for obstacle in (False, True):
            for a, b in zip(parts.marker_loads(obstacle), one.marker_loads(obstacle)):
                np.testing.assert_array_equal(a, b)
        for name in ("segment_force", "segment_torque", "obstacle_total_force", "obstacle_total_torque"):
            np.testing.assert_array_equal(getattr(parts, name).numpy(), getattr(one, name).numpy())
        pairs = [np.array(sorted(map(tuple, c.pair_list()))) for c in (parts, one)]
        np.testing.assert_array_equal(*pairs)
        assert parts.diagnostics() == one.diagnostics()
        listed += [c.search.listed.numpy()[0] for c in (parts, one)]
        obstacle_pairs += int((pairs[0][:, 1] < 0).sum()) if len(pairs[0]) else 0
        force = max(force, float(np.abs(parts.marker_loads(obstacle=True)[0]).sum()))
    print(
        f"points listed over the searches: {listed[0]} with the parts' capsules, {listed[1]} with one; "
        f"{obstacle_pairs} sphere-impeller pairs, largest summed |F| on the impeller {force:.4g}"
    )
    assert obstacle_pairs > 0 and force > 0.0  # the impeller did touch the spheres


def test_bodies_between_the_blades_are_not_near_the_impeller(device):
    """Four spheres in the swept disc midway between the blades, 1.7 cells from the nearest
    blade's capsule: one capsule about the axis holds them, so they are the impeller's
    neighbours and all their points are listed; the impeller's own capsules list none."""
    text = assign(SINGLE.read_text(), "domain.size=[32, 32, 32]")
    for assignment in ("impeller.diameter=20", "impeller.blade_width=4", "impeller.ramp_steps=0"):
        text = assign(text, assignment)
    scene = Scene.from_text(text, name="between")
    cx, cy, cz = scene.impeller.centre
    centres = [(cx + 7.0 * math.cos(a), cy + 7.0 * math.sin(a), cz) for a in np.radians([45.0, 135.0, 225.0, 315.0])]
    stirred = StirredSpheres(scene, centres, device)
    stirred.evaluate(0)
    counts = {
        name: (int(c.neighbours.count.numpy()[c.n_bodies]), int(c.search.listed.numpy()[0]))
        for name, c in (("parts", stirred.parts), ("single", stirred.single))
    }
    print(f"(bodies near the impeller, points listed): {counts}")
    assert counts["single"] == (4, stirred.markers.n_markers)
    assert counts["parts"] == (0, 0)


def revolutions(scene, device, count):
    """Run `count` revolutions; the last one's mean drive torque, its per-step torques, and the
    mean dissipation over it (sampled every 8 steps)."""
    sim = Simulation(scene, device)
    revolution = scene.output.interval
    sim.advance((count - 1) * revolution)
    previous = sim.observables()["torque_fluid"]
    budget, dissipation = EnergyBudget(sim.fluid), []
    for _ in range(revolution // 8):
        sim.advance(8)
        dissipation.append(budget.measure()[0])
    return sim, previous, sim.observables(), float(np.mean(dissipation))


def test_single_phase_tank_pumps_down_and_its_power_is_dissipated(device):
    """Re = 2, second revolution: the flow through the swept disc goes down, the fluid's torque
    opposes the rotation at every step, the power is periodic (within 1 % of the revolution
    before) and 2 pi N Gamma equals the dissipation within 15 % (measured 11.9 %; converging
    with resolution: tools/tank_energy.py)."""
    scene = single()
    s = scene.impeller
    sim, previous, row, dissipation = revolutions(scene, device, 2)
    u = sim.fluid.velocity()
    x = np.arange(scene.domain.shape[0]) + 0.5
    cx, cy, cz = s.centre
    r = np.hypot(x[:, None, None] - cx, x[None, :, None] - cy) + 0.0 * x[None, None, :]
    disc = (r < 0.5 * s.diameter) & (np.abs(x[None, None, :] - cz) < s.blade_half_height)
    down = float(u[..., 2][disc].mean())
    power = 2.0 * math.pi * s.revolutions_per_step * row["torque_fluid"]
    print(
        f"mean axial velocity in the swept disc {down:.3e} (tip speed {s.tip_speed:.3g}); power {power:.5e}, "
        f"dissipation {dissipation:.5e}, ratio {dissipation / power:.4f}; revolution before {previous:.5e} -> "
        f"{row['torque_fluid']:.5e}"
    )
    assert down < -1e-3 * s.tip_speed
    assert (row["torque_steps"][:, 0] > 0.0).all()  # the drive torque: the fluid's load turns against the rotation
    assert row["torque_fluid"] == pytest.approx(previous, rel=0.01)
    assert dissipation == pytest.approx(power, rel=0.15)


def test_creeping_flow_power_number_times_reynolds_is_constant(device):
    """Po Re = 2 pi Gamma / (rho N nu D^3) at fixed N and D: nu = 0.1 and 0.05 (Re = 0.5 and 1)
    agree within 5 % (measured 3.3 %), averaged over a quarter revolution (the four blades' period)."""
    po_re = []
    for tau in (0.8, 0.65):
        scene = single(
            f"fluid.tau={tau}", "impeller.steps_per_revolution=2880", "impeller.ramp_steps=200", "output.interval=720"
        )
        sim = Simulation(scene, device)
        sim.advance(680)
        sim.observables()
        sim.advance(720)
        s = scene.impeller
        reynolds = units.impeller_reynolds(s.revolutions_per_step, s.diameter, scene.fluid.viscosity)
        assert reynolds <= 1.0 + 1e-9
        po_re.append(sim.observables()["power_number"] * reynolds)
    print(f"Po Re at nu = 0.1 and 0.05: {po_re[0]:.4f}, {po_re[1]:.4f} ({100 * (po_re[1] / po_re[0] - 1):+.2f} %)")
    assert po_re[1] == pytest.approx(po_re[0], rel=0.05)


def test_solids_torque_is_the_reaction_on_a_cylinder_in_a_blades_path(device):
    """A fixed cylinder that blade 1 sweeps into: the angular impulse about the axis that the
    contacts give it equals minus the solids torque impulse the series records for the impeller;
    the turning impeller alone brings the searches, at most skin / marker_speed + 1 steps apart."""
    text = assign(SINGLE.read_text(), "impeller.ramp_steps=0")
    text += """
[gravity]
g = [0.0, 0.0, 0.0]
[particles]
shape = "cylinder"
diameter = 3
aspect = 2
motion = "fixed"
[[particles.list]]
position = [9.5, 16.0, 12.0]
axis = [0.0, 0.0, 1.0]
"""
    scene = Scene.from_text(assign(text, "output.interval=120"), name="blade_hits")
    sim = Simulation(scene, device)
    centre, impulse, searched = np.asarray(scene.impeller.centre), 0.0, []
    for step in range(120):
        sim.step()
        c = sim.contacts
        if c.search.steps.numpy()[0] == 0:
            searched.append(step)
        force, torque = c.segment_force.numpy()[0].astype(np.float64), c.segment_torque.numpy()[0].astype(np.float64)
        impulse += torque[2] + np.cross(sim.bodies.position[0] - centre, force)[2]
    row = sim.observables()
    solids = row["torque_solids"] * 120  # drive torque: minus the contacts' torque on the impeller
    assert len(searched) > 2  # the impeller's motion alone brought searches
    apart = np.diff(searched)
    print(
        f"cylinder's angular impulse {impulse:.6e}, impeller's solids drive-torque impulse {solids:.6e}; "
        f"{len(searched)} searches, {apart.min()} to {apart.max()} steps apart (skin {c.skin:.3g}, "
        f"marker speed {sim.impeller.marker_speed:.4g})"
    )
    assert apart.max() <= c.skin / sim.impeller.marker_speed + 1.0
    assert abs(impulse) > 1.0  # the blade did hit it
    assert solids == pytest.approx(impulse, rel=1e-4)


BAD = {
    "larger than the tank": ("impeller.diameter=30", "impeller.diameter"),
    "crossing the bottom": ("impeller.clearance=2", "impeller.clearance"),
    "crossing the lid": ("impeller.clearance=23", "impeller.clearance"),
    "blade narrower than 2 cells": ("impeller.blade_width=1.5", "impeller.blade_width"),
    "blade thinner than 2 cells": ("impeller.blade_thickness=1", "impeller.blade_thickness"),
    "negative ramp": ("impeller.ramp_steps=-1", "impeller.ramp_steps"),
    "shaft wider than the hub": ("impeller.shaft_diameter=5", "impeller.shaft_diameter"),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_impeller_is_refused_with_exit_2_naming_the_key(case, tmp_path, capsys):
    assignment, key = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(assign(SINGLE.read_text(), assignment))
    assert main(["check", str(path)]) == 2
    message = capsys.readouterr().err.strip()
    assert key in message and len(message.splitlines()) == 1, message


def test_check_reports_the_impeller_numbers(capsys):
    """D, N, steps per revolution, tip speed pi N D and its Mach number (the scene's Mach estimate)."""
    assert main(["check", str(SCENES / "tank_single.toml")]) == 0
    out = capsys.readouterr().out
    lines = {" ".join(line.split()) for line in out.splitlines()}  # columns aligned to the longest key
    for entry in (
        "impeller_diameter 170.07",
        "revolutions_per_step 0.00025",
        "steps_per_revolution 4000",
        "tip_speed 0.1335",
        "tip_mach 0.2313",
        "impeller_reynolds 86.99",
        "Mach estimate 0.231 (fastest of: blade-tip speed 0.134)",
    ):
        assert any(line.startswith(entry) for line in lines), entry
