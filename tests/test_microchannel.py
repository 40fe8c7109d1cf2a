"""The micro channel of Derksen (2020) §5.2: flow-rate control, the clamped fiber, their scene keys."""

from pathlib import Path

import numpy as np
import pytest

from warpfib.bodies import quat_rotate, quat_rotate_inverse
from warpfib.scene import Scene, SceneError
from warpfib.markers import RETRACTION
from warpfib.simulation import Simulation

SCENES = Path(__file__).resolve().parents[1] / "scenes"
CI = (SCENES / "ci_microchannel.toml").read_text()
FLOW_SECTION = CI[CI.index("[flow]") : CI.index("[groups]")]

DUCT = """
[domain]
size = [3, 8, 12]
faces = { x = "periodic", y = "wall", z = "wall" }
[fluid]
tau = 1.0
[flow]
superficial_velocity = 1e-3
[run]
steps = 1200
"""


def duct_mean_velocity(force, a, b, nu, terms=50):
    """Mean velocity of a rectangular duct a x b (a <= b) driven by a body force per unit mass."""
    n = np.arange(1, 2 * terms, 2)
    series = np.sum(np.tanh(n * np.pi * b / (2 * a)) / n**5)
    return force * a**2 / (12 * nu) * (1 - 192 * a / (np.pi**5 * b) * series)


def test_flow_rate_control_holds_the_target_in_an_empty_channel(device):
    """Within 1 % of U after 1200 steps (3 viscous times 8^2/nu); the device measurement is the
    grid's mean velocity (1e-4), and the force it settled on drives U through the duct within
    2 % of the analytic series (so U is the real superficial velocity, not a controller artefact)."""
    scene = Scene.from_text(DUCT)
    sim = Simulation(scene, device)
    sim.advance(scene.steps)
    row = sim.observables()
    assert row["superficial_velocity"] == pytest.approx(1e-3, rel=0.01)
    assert sim.fluid.velocity()[..., 0].mean() == pytest.approx(row["superficial_velocity"], rel=1e-4)
    expected = duct_mean_velocity(row["body_force"], 8, 12, scene.fluid.viscosity)
    assert row["superficial_velocity"] == pytest.approx(expected, rel=0.02)


def ci_scene(chi, bending="rod"):
    text = CI.replace("chi = 1e-3 ", f"chi = {chi:g} ").replace("clamp = true", f'clamp = true\nbending = "{bending}"')
    return Scene.from_text(text, name=f"ci_microchannel_chi{chi:g}_{bending}")


def tip_in_world(sim):
    """World displacement of the tip over l, from the body-frame (x2, x3) tip deflection."""
    tip = sim.observables()["tip_deflection"][0]
    return quat_rotate(sim.bodies.quat[0], np.concatenate([[0.0], tip]))


def test_small_chi_tip_deflection_is_proportional_to_one_over_ei(device):
    """chi = 1e-4 and 2e-4 at d = 4 (tip ~ 0.007 l, 0.1 cell), the scene's 600 steps: the tip
    deflection doubles within 2 % (the bent fiber barely changes the flow) and points downstream.
    The bending loads are the fluid's force as it is (the clamp takes the net force): they add
    up to the lateral force on the fiber (to round-off)."""
    tips = []
    for chi in (1e-4, 2e-4):
        sim = Simulation(ci_scene(chi), device)
        sim.advance(sim.scene.steps)
        tips.append(tip_in_world(sim))
        lateral = quat_rotate_inverse(sim.bodies.quat, sim.hydrodynamic_loads()[0])[0, 1:]
        h = sim.particles.length / sim.n_segments
        np.testing.assert_allclose(sim.observables()["bending_load"][0].sum(axis=0) * h, lateral, rtol=1e-6)
    soft, stiff = tips[1], tips[0]
    assert stiff[0] > 0.002  # downstream, along +x
    assert np.abs(stiff[1:]).max() < 1e-3 * stiff[0]  # no sideways or axial component
    assert soft[0] / stiff[0] == pytest.approx(2.0, rel=0.02)


def test_clamped_end_stays_at_the_wall_and_the_fiber_does_not_move(device):
    """A soft fiber, the linear beam (chi = 1e-2, tip ~ 0.4 l after 300 steps): the body pose does
    not change at all, and the clamped end cap stays on the wall: its markers' mean height is the
    retraction to 1e-2 cells (without holding the clamp, the bent centreline's shortening lifts
    it 0.66). The rod starts its edges at the clamp: tests/test_fiber.py."""
    scene = ci_scene(1e-2, "linear")
    sim = Simulation(scene, device)
    sim.advance(300)
    assert tip_in_world(sim)[0] > 0.3
    np.testing.assert_array_equal(sim.bodies.position, scene.particles.positions)
    np.testing.assert_array_equal(sim.bodies.quat, scene.particles.quaternions)
    np.testing.assert_array_equal(sim.bodies.velocity, 0.0)
    position, normal = sim.markers.position.numpy(), sim.markers.normal.numpy()
    cap = normal[:, 2] < -0.9  # the clamped end's cap faces the z- wall
    assert cap.sum() > 10
    assert position[cap, 2].mean() == pytest.approx(RETRACTION, abs=1e-2)
    assert position[:, 2].min() > 0.0


def test_flow_state_resumes_bit_identically(device):
    """A checkpoint holds the controller: 40 + 20 steps give the 60-step run exactly."""
    scene = ci_scene(1e-3)
    whole = Simulation(scene, device)
    whole.advance(60)
    first = Simulation(scene, device)
    first.advance(40)
    resumed = Simulation(scene, device)
    resumed.load_state(first.steps, first.state())
    resumed.advance(20)
    assert resumed.flow.force == whole.flow.force
    for key, value in whole.fiber.state().items():
        np.testing.assert_array_equal(resumed.fiber.state()[key], value, err_msg=key)
    np.testing.assert_array_equal(resumed.fluid.populations.numpy(), whole.fluid.populations.numpy())


BAD = {
    "clamped end off the wall": (
        ("position = [29.0, 2.5, 8.6]", "position = [29.0, 2.5, 10.0]"),
        ["particles.clamp = true is not allowed for particles.list[0]", "1.4 cells from the z- wall", "within 1 cell"],
    ),
    "clamped end facing away": (
        ("axis = [0.0, 0.0, 1.0]", "axis = [0.0, 0.0, -1.0]"),
        ["particles.clamp = true is not allowed for particles.list[0]", "within 1 cell of a wall"],
    ),
    "rigid clamp": (("rigid = false", "rigid = true"), ["particles.clamp = true needs particles.rigid = false"]),
    "free clamp": (
        ("clamp = true", 'clamp = true\nmotion = "free"'),
        ['particles.motion = "free" is not allowed with particles.clamp = true'],
    ),
    "flow without a periodic axis": (
        ('x = "periodic"', 'x = "wall"'),
        ["flow.superficial_velocity = 0.0016667 needs a periodic axis", "domain.faces"],
    ),
    "flow along a wall axis": (
        ('axis = "x"', 'axis = "z"'),
        ['flow.axis = "z" is not allowed', 'a periodic axis of domain.faces ("x" here)'],
    ),
    "chi without a flow": ((FLOW_SECTION, ""), ["groups.chi = rho nu U l^2 d / EI needs the superficial velocity U"]),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_micro_channel_scene_names_the_key(case):
    (old, new), fragments = BAD[case]
    assert old in CI
    with pytest.raises(SceneError) as err:
        Scene.from_text(CI.replace(old, new))
    for fragment in fragments:
        assert fragment in str(err.value)
