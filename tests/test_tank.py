"""The stirred tank: the paper's numbers in the tank scenes, the settled bed, a run from it
(impeller inserted, power numbers, plots, playback, resume), and per-run scene overrides.

The tiny tank is scenes/ci_tank.toml (four d = 4 cylinders, D = 10, 16^3).
"""

import json
import math
import tomllib
from pathlib import Path

import h5py
import numpy as np
import pytest

from warpfib import units
from warpfib.bed import BED_FILE, REST, fastest_fraction, settle
from warpfib.cli import main
from warpfib.io.checkpoint import read_checkpoint
from warpfib.scene import Scene, SceneError
from warpfib.scene.overrides import assign, without_table
from warpfib.scene.placement import Geometry, body_x
from warpfib.tank import TankRun

SCENES = Path(__file__).resolve().parents[1] / "scenes"
TINY = SCENES / "ci_tank.toml"
PAPER = {"impeller_reynolds": 87.0, "shields": 9.08, "archimedes": 4.15, "solids_fraction": 0.148}


def test_tank_lattice_follows_from_the_papers_groups():
    """D = Re d / sqrt(Ar theta) = 170 cells at d = 12 (the paper's 170), and the derived nu and g
    give back Re, theta and Ar."""
    for d, steps in ((12, 4000), (8, 2667)):
        t = units.tank_lattice(87.0, 9.08, 4.15, 1.25, d, steps)
        n = 1.0 / steps
        assert units.impeller_reynolds(n, t.diameter, t.viscosity) == pytest.approx(87.0)
        assert units.shields(n, t.diameter, t.gravity, 1.25, d) == pytest.approx(9.08)
        assert units.archimedes(t.gravity, 1.25, d, t.viscosity) == pytest.approx(4.15)
        assert t.tau == pytest.approx(units.tau_for_viscosity(t.viscosity))
    assert units.tank_lattice(87.0, 9.08, 4.15, 1.25, 12, 4000).diameter == pytest.approx(170.0, abs=0.1)
    assert units.particle_count(0.148, 251 * 251 * 240, math.pi * 36 * 48) in (411, 412)  # the paper's 411: 0.1476


@pytest.mark.parametrize("name", ["tank_l4", "tank_l6", "tank_l4_d8", "tank_l6_d8"])
def test_tank_scenes_have_the_papers_groups(name):
    """Re, theta, Ar and phi of each tank scene within 0.5 % of the paper's (one particle placed
    instead of hundreds: the groups do not depend on where they are)."""
    text = (SCENES / f"{name}.toml").read_text()
    count = tomllib.loads(text)["particles"]["count"]
    derived = Scene.from_text(assign(text, "particles.count=1")).derived()
    derived["solids_fraction"] = units.solids_fraction(count, derived["particle_volume"], derived["cell_count"])
    for key, value in PAPER.items():
        assert derived[key] == pytest.approx(value, rel=0.005), key
    assert derived["tip_mach"] == pytest.approx(0.231, abs=0.001)  # pi N D at one revolution in 4000 steps, d = 12


@pytest.mark.parametrize("name", ["tank_l4", "tank_l6", "tank_l4_d8", "tank_l6_d8"])
def test_tank_scenes_run_150_revolutions_with_a_row_every_tenth_of_one(name):
    """Rows every 0.1/N to within one step (the paper's flow time scale, 400 steps at d = 12),
    >= 150 revolutions (>= 100 to the steady state and 25 to average over), and the ramp of one
    revolution that puts the turned revolutions 0.5 behind tN."""
    scene = Scene.from_text(assign((SCENES / f"{name}.toml").read_text(), "particles.count=1"))  # no placement of 411
    revolution = scene.impeller.steps_per_revolution
    assert abs(scene.output.interval - 0.1 * revolution) <= 1.0
    assert scene.steps >= 150 * revolution
    assert scene.output.checkpoint == pytest.approx(10 * revolution, rel=0.01)
    assert 0.5 * scene.impeller.ramp_steps / revolution == pytest.approx(0.5)


def test_single_phase_tank_scenes_match_the_suspension_ones():
    for single, suspension in (("tank_single", "tank_l4"), ("tank_single_d8", "tank_l4_d8")):
        a, b = (tomllib.loads((SCENES / f"{n}.toml").read_text()) for n in (single, suspension))
        assert a["impeller"] == b["impeller"] and a["fluid"] == b["fluid"] and a["domain"] == b["domain"]


def test_the_finest_single_phase_tank_is_the_paper_one_at_d_16():
    """tank_single_d16: D = 16/12 of the paper's 170.07 cells, Re = 87 and the tip Mach number of
    d = 12, so the three single-phase scenes differ only in resolution."""
    fine, paper = (Scene.load(SCENES / f"{n}.toml") for n in ("tank_single_d16", "tank_single"))
    assert fine.impeller.diameter == pytest.approx(16 / 12 * paper.impeller.diameter, rel=1e-3)
    a, b = fine.derived(), paper.derived()
    assert a["impeller_reynolds"] == pytest.approx(87.0, rel=0.005)
    assert a["tip_mach"] == pytest.approx(b["tip_mach"], rel=0.005)
    assert [n / f for n, f in zip(fine.domain.shape, paper.domain.shape)] == pytest.approx([16 / 12] * 3, rel=0.005)


def test_set_changes_one_key_and_keeps_the_comments():
    text = (SCENES / "tank_l4.toml").read_text()
    changed = assign(text, "groups.sigma=15")
    assert tomllib.loads(changed) == tomllib.loads(text) | {"groups": tomllib.loads(text)["groups"] | {"sigma": 15}}
    assert "# Left open by the paper" in changed
    assert tomllib.loads(assign(text, 'flow.axis="x"'))["flow"] == {"axis": "x"}  # a new table
    assert "impeller" not in tomllib.loads(without_table(text, "impeller"))
    for bad in ("groups.sigma", "sigma=15", "groups.sigma=fifteen", "groups.sigma=", "groups.sigma.x=1"):
        with pytest.raises(SceneError):
            assign(text, bad)


@pytest.fixture(scope="module")
def bed(tmp_path_factory):
    out = tmp_path_factory.mktemp("bed")
    rest = settle(Scene.load(TINY), out, "cpu", budget=4000, progress=False)
    return out, rest


def test_tiny_bed_rests_without_overlaps_at_its_solids_fraction(bed):
    """warpfib bed: at rest (fastest body < 1 % of the Stokes bound), no particle overlapping
    another or a wall, all on the bottom half, and the solids fraction the scene asks for."""
    out, rest = bed
    scene = Scene.load(TINY)
    saved = read_checkpoint(out / BED_FILE)
    text, step, state = saved.scene, saved.step, saved.state
    assert set(state) == {"bodies/time", "bodies/position", "bodies/quat", "bodies/velocity", "bodies/omega"}
    assert "[impeller]" not in text
    position, quat = state["bodies/position"], state["bodies/quat"]
    geometry = Geometry(scene.particles, scene.domain)
    gaps = [gap for _, _, gap in geometry.close_pairs(position, body_x(quat), 1.0)]  # pairs closer than a cell
    walls = geometry.wall_gaps(position, body_x(quat))
    fraction = fastest_fraction(scene, state["bodies/velocity"])
    print(
        f"bed after {step} steps: fastest at {100 * fraction:.3f} % of the Stokes bound; closest pair gap "
        f"{min(gaps):.3f}, closest wall gap {walls.min():.3f}, highest centre {position[:, 2].max():.2f}"
    )
    assert rest.holds and rest.step == step and fraction < REST
    assert min(gaps) > -0.2 and walls.min() > -0.2  # capsule gaps: the contact springs let surfaces in by < 0.2
    assert position[:, 2].max() < 0.5 * scene.domain.shape[2]
    v_p = scene.particles.volume
    assert scene.particles.count * v_p / scene.domain.volume == pytest.approx(units.solids_fraction(4, v_p, 16**3))


def test_run_from_the_bed_records_power_plots_and_resumes_bit_identically(bed, tmp_path, capsys):
    """The impeller goes in over the bed; the series holds finite power numbers from the first
    interval on, float32 particle arrays, and a resumed leg writes the same rows as one run."""
    out, _ = bed
    tiny = str(TINY)
    assert main(["run", tiny, "--device", "cpu", "--quiet", "--out", str(tmp_path / "no_bed")]) == 2
    assert "particle 2" in capsys.readouterr().err  # the upper layer: inside the impeller's hub
    whole, legs = tmp_path / "whole", tmp_path / "legs"
    assert main(["run", tiny, "--from-bed", str(out), "--device", "cpu", "--quiet", "--out", str(whole)]) == 0
    assert (
        main(["run", tiny, "--from-bed", str(out), "--device", "cpu", "--quiet", "--out", str(legs), "--steps", "100"])
        == 0
    )
    steps = str(Scene.load(TINY).steps)  # the legs' run recorded a target of 100
    assert main(["resume", str(legs), "--device", "cpu", "--quiet", "--steps", steps]) == 0
    with h5py.File(whole / "series.h5") as a, h5py.File(legs / "series.h5") as b:
        s, t = a["series"], b["series"]
        bed_state = read_checkpoint(out / BED_FILE).state
        assert np.array_equal(s["position"][0], bed_state["bodies/position"].astype(np.float32))
        assert s["position"].dtype == np.float32 and s["power_number"].dtype == np.float64
        po = s["power_number"][1:]
        assert np.isfinite(po).all() and (po > 0).all()
        assert np.allclose(s["power_number"][1:], s["power_number_fluid"][1:] + s["power_number_solids"][1:])
        for name in ("torque_fluid", "torque_solids", "position", "torque_steps"):
            assert np.array_equal(s[name][:], t[name][:], equal_nan=True), name
    # tN = steps N on every row, a row every output.interval; revolutions turned trail tN by half the ramp
    scene, run = Scene.load(TINY), TankRun.load(whole)
    n = 1.0 / scene.impeller.steps_per_revolution
    assert np.array_equal(run.step, np.arange(0, scene.steps + 1, scene.output.interval))
    assert np.allclose(run.time_n, run.step * n, rtol=1e-12)
    past = run.step >= scene.impeller.ramp_steps
    assert past.sum() == 2 and np.allclose(
        run.revolutions[past], run.time_n[past] - 0.5 * scene.impeller.ramp_steps * n
    )
    assert run.steady() is None  # a third of a revolution: no window of 25 yet
    assert main(["plot", str(whole)]) == 0
    assert {p.name for p in (whole / "plots").iterdir()} >= {"tank_height_deflection.png", "tank_power_number.png"}
    with h5py.File(whole / "series.h5", "r+") as f:  # derived values that name N impeller_speed, as they once did
        derived = json.loads(f.attrs["derived"])
        derived["impeller_speed"] = derived.pop("revolutions_per_step")
        f.attrs["derived"] = json.dumps(derived)
    assert np.array_equal(TankRun.load(whole).time_n, run.time_n)


def test_playback_turns_the_impeller(bed, tmp_path):
    """playback.usd: the impeller mesh and one turn sample per frame, 2 pi times the revolutions."""
    pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom

    out, _ = bed
    run = tmp_path / "run"
    assert main(["run", str(TINY), "--from-bed", str(out), "--device", "cpu", "--quiet", "--out", str(run)]) == 0
    stage = Usd.Stage.Open(str(run / "playback.usd"))
    frame = UsdGeom.Xform.Get(stage, "/World/Impeller")
    turn = next(op for op in frame.GetOrderedXformOps() if op.GetOpType() == UsdGeom.XformOp.TypeRotateZ)
    with h5py.File(run / "series.h5") as f:
        steps, revolutions = f["series/step"][:], f["series/impeller_revolutions"][:]
    assert turn.GetTimeSamples() == [float(s) for s in steps]
    for step, r in zip(steps, revolutions):
        assert turn.Get(float(step)) == pytest.approx(360.0 * r)
    assert UsdGeom.Mesh.Get(stage, "/World/Impeller/Blades").GetPointsAttr().Get()


def test_a_bed_of_other_particles_is_refused(bed, tmp_path, capsys):
    out, _ = bed
    other = tmp_path / "other.toml"
    other.write_text(assign(TINY.read_text(), "particles.aspect=1.5"))
    assert (
        main(["run", str(other), "--from-bed", str(out), "--device", "cpu", "--quiet", "--out", str(tmp_path / "r")])
        == 2
    )
    assert "the bed's particles" in capsys.readouterr().err
