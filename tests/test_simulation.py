"""Whole steps: a settling cylinder, a neutrally buoyant cylinder in shear, `warpfib run`."""

from pathlib import Path

import h5py
import numpy as np
import pytest

from warpfib.cli import main
from warpfib.scene import Scene
from warpfib.simulation import Simulation

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def test_rigid_cylinder_settles_to_a_plateau_without_drift(device):
    """d = 6 cells, Ar = 4.15, gamma = 1.25: the settling speed levels off; no sideways drift or turn."""
    scene = Scene.load(SCENES / "ci_settling.toml")
    sim = Simulation(scene, device)
    start = sim.bodies.position.copy()
    speeds = []
    for _ in range(3):
        sim.advance(200)
        speeds.append(-sim.bodies.velocity[0, 2])
    d = scene.particles.diameter
    assert speeds[0] > 0.0
    assert abs(speeds[2] - speeds[1]) < 0.02 * speeds[2]  # plateau
    drift = np.abs(sim.bodies.position - start)[0, :2]
    assert drift.max() < 1e-3 * d
    axis = scene.particles.axes[0]
    from warpfib.bodies import quat_rotate

    turned = quat_rotate(sim.bodies.quat, np.array([[1.0, 0.0, 0.0]]))[0]
    tip_shift = 0.5 * scene.particles.length * np.linalg.norm(turned - axis)
    assert tip_shift < 1e-3 * d


SHEAR = """
[domain]
size = [24, 16, 20]
faces = {x = "periodic", y = "periodic", z = "wall"}
wall_velocity = {"z-" = [-0.01, 0.0, 0.0], "z+" = [0.01, 0.0, 0.0]}
[fluid]
tau = 0.8
[particles]
shape = "cylinder"
diameter = 6
aspect = 2
gamma = 1.0
[[particles.list]]
position = [12.0, 8.0, 10.0]
axis = [1.0, 0.0, 0.0]
[run]
steps = 2000
"""


def test_neutrally_buoyant_cylinder_in_shear_stays_bounded(device):
    """gamma = 1 is where explicit fluid–body coupling goes unstable; it must not here.

    Shear rate G = 2 U / H; the cylinder turns with the flow's vorticity (0 < omega_y < G) and,
    at the centre line, does not run away.
    """
    scene = Scene.from_text(SHEAR)
    sim = Simulation(scene, device)
    sim.advance(scene.steps)
    rate = 2 * 0.01 / 20
    b = sim.bodies
    assert np.isfinite(b.velocity).all() and np.isfinite(b.omega).all()
    assert np.abs(b.velocity).max() < 0.1 * 0.01
    assert 0.0 < b.omega[0, 1] < rate
    assert np.abs(b.position[0] - [12.0, 8.0, 10.0])[2] < 0.5


def test_run_writes_a_flushed_series(device, tmp_path):
    assert (
        main(
            [
                "run",
                str(SCENES / "ci_settling.toml"),
                "--device",
                device,
                "--out",
                str(tmp_path),
                "--steps",
                "200",
                "--quiet",
            ]
        )
        == 0
    )
    with h5py.File(tmp_path / "series.h5") as f:
        assert f.attrs["scene"] == (SCENES / "ci_settling.toml").read_text()
        assert list(f["series/step"][:]) == [0, 100, 200]
        re = f["series/settling_reynolds"][:, 0]
        assert re[0] == 0.0 and re[2] > re[1] > 0.0


def test_scene_without_particles_runs_the_lattice_alone(device):
    scene = Scene.from_text("[domain]\nsize = [8, 8, 8]\n[fluid]\ntau = 0.8\n[run]\nsteps = 3\n")
    sim = Simulation(scene, device)
    assert not sim.fluid.config.force_field and sim.ib is None
    sim.advance(3)
    assert sim.steps == 3


def flexible_ci_scene(sigma):
    text = (SCENES / "ci_settling.toml").read_text()
    text = text.replace("\nAr = 4.15 ", f"\nAr = 4.15\nsigma = {sigma} ")
    text = text.replace("\ngamma = 1.25", '\ngamma = 1.25\nrigid = false\nsegments = 10\nbending = "linear"')
    return Scene.from_text(text, name=f"flexible_sigma{sigma}")


def test_flexible_cylinder_bends_ends_up_and_linearly_in_one_over_sigma(device):
    """Settling at d = 6, the paper's linear beam: the ends trail the middle (dw_z < 0, body z =
    world z), and doubling sigma halves dw within 10 % (linear range); bending keeps the beam
    constraints. (The rod: tests/test_fiber.py.)"""
    deflections = []
    for sigma in (5.0, 10.0):
        sim = Simulation(flexible_ci_scene(sigma), device)
        sim.advance(300)
        row = sim.observables()
        deflections.append(row["delta_w"][0])
        w = sim.fiber.deflection()[0]
        assert abs(w.sum(axis=0)).max() < 1e-9 * abs(w).max()  # zero mean deflection
    (dw5, dw10) = deflections
    assert dw5[1] < 0.0  # ends above the middle
    assert abs(dw5[0]) < 0.05 * abs(dw5[1])  # no sideways bow
    assert dw5[1] / dw10[1] == pytest.approx(2.0, rel=0.1)


def test_rigid_scene_pays_nothing_for_bending(device):
    sim = Simulation(Scene.load(SCENES / "ci_settling.toml"), device)
    assert sim.fiber is None and sim.n_segments == 1
    assert "deflection" not in sim.observables()


def test_cylinder_lands_on_the_bottom_wall_and_rests_on_contacts(device):
    """Started 3 cells above the floor with Ar = 40: lubrication slows it, the elastic spring
    holds it near delta0 = 0.5 (never touching: gap > 0.1) and it comes to rest."""
    text = (SCENES / "ci_settling.toml").read_text()
    text = text.replace("position = [18.0, 9.0, 27.0]", "position = [18.0, 9.0, 6.0]").replace(
        "Ar = 4.15 ", "Ar = 40.0 "
    )
    sim = Simulation(Scene.from_text(text), device)
    rows = []
    for _ in range(16):
        sim.advance(50)
        rows.append(sim.observables())  # extremes since the previous read
    row = rows[-1]
    assert row["wall_contacts"] > 0 and row["contact_pairs"] == 0
    assert 0.1 < min(r["smallest_gap"] for r in rows) < 0.5
    assert 0.1 < min(r["closest_distance"] for r in rows) < 0.5  # to a wall the point distance is delta
    assert np.abs(sim.bodies.velocity).max() < 1e-5
    assert np.isfinite(sim.bodies.omega).all()


def test_a_particle_leaving_the_domain_stops_the_run(device):
    sim = Simulation(Scene.load(SCENES / "ci_settling.toml"), device)
    state = sim.bodies.state()
    state["position"][0, 2] = -5.0  # as after a blow-up
    sim.bodies.from_state(state)
    with pytest.raises(FloatingPointError, match="particle 0 left the domain"):
        sim.check_diverged()


def test_a_non_finite_load_is_reported_with_its_step(device):
    """The device flags the first step whose load went non-finite; the check names it."""
    sim = Simulation(Scene.load(SCENES / "ci_settling.toml"), device)
    sim.advance(3)
    sim.check_diverged()
    g = sim.fluid.populations.numpy()
    g[:, 25:30, 7:12, 10:26] = np.nan  # (q, z, y, x): the fluid around the cylinder blows up
    sim.fluid.load_populations(g, sim.steps)
    sim.advance(2)
    with pytest.raises(FloatingPointError, match="non-finite load on a particle at step 4"):  # the step from 3
        sim.check_diverged()
