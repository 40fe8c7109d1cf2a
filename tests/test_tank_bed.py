"""`warpfib bed`: the README's tiny tank path run as written, the rest criteria of its bed, the
budget of a call and the continuation of the next.

The tiny tank is scenes/ci_tank.toml (four d = 4 cylinders in two crossed layers, 16^3): the
Stokes settling bound is 0.0185 cells a step, so the upper layer (centres at z = 9) needs at
least 379 steps to fall to d/2 above the floor, and the window is 500 steps (two diameters at
the bound, in whole output intervals of 100).
"""

import dataclasses
import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from readme import run_block, run_in

from warpfib.bed import BED_FILE, REST, STILL, bed_scene, rest_of, start_drop, window_steps
from warpfib.cli import NOT_SETTLED, main
from warpfib.io.checkpoint import read_checkpoint
from warpfib.io.rundir import CHECKPOINT_FILE, SERIES_FILE
from warpfib.run import resume
from warpfib.scene import Scene

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "scenes" / "ci_tank.toml"


def _bed(out, *options) -> int:
    return main(["bed", str(TINY), "--out", str(out), "--device", "cpu", "--quiet", *options])


def _series(out) -> tuple:
    """Steps, centres and speeds of a bed's series rows."""
    with h5py.File(Path(out) / SERIES_FILE, "r") as f:
        return f["series/step"][:], f["series/position"][:], np.linalg.norm(f["series/velocity"][:], axis=-1)


def _window(steps, x, start, d) -> tuple:
    """Over the rows from step `start` on: the ranges of the mean and the highest centre height
    (in d), and the farthest any centre got from where it was at `start` (cells)."""
    x = x[steps >= start]
    z = x[:, :, 2]
    return np.ptp(z.mean(axis=1)) / d, np.ptp(z.max(axis=1)) / d, np.linalg.norm(x - x[0], axis=-1).max()


@pytest.fixture(scope="module")
def readme_tank(tmp_path_factory) -> tuple:
    """The README's tiny tank block run as written in a working directory holding the scenes:
    (that directory, the command lines, their (exit status, what each printed))."""
    folder = tmp_path_factory.mktemp("readme")
    commands, results = run_block(folder, "warpfib bed scenes/ci_tank.toml")
    return folder, commands, results


def test_readme_tiny_tank_path_runs_as_written(readme_tank):
    """bed, run from it (flexible), plot: each command exits 0, as the README's block has them."""
    folder, commands, results = readme_tank
    assert [c[:2] for c in commands] == [["warpfib", "bed"], ["warpfib", "run"], ["warpfib", "plot"]]
    assert "particles.rigid=false" in commands[1]
    assert [status for status, _ in results] == [0, 0, 0], results
    bed, run = folder / commands[0][commands[0].index("--out") + 1], folder / commands[2][2]
    assert (bed / BED_FILE).is_file()
    assert {p.name for p in (run / "plots").iterdir()} >= {"tank_height_deflection.png", "tank_power_number.png"}
    with h5py.File(run / SERIES_FILE, "r") as f:
        assert "deflection" in f["series"] and np.isfinite(f["series/power_number"][1:]).all()


def test_check_takes_the_bed_that_run_starts_from(readme_tank):
    """check refuses the tank's random start, which puts a particle into the impeller, as run
    does; from the README's bed, which lies clear of it, it goes ahead, as the README's run does."""
    folder, commands, _ = readme_tank
    bed = commands[0][commands[0].index("--out") + 1]
    assert run_in(folder, ["warpfib", "check", "scenes/ci_tank.toml"])[0] == 2
    status, printed = run_in(folder, ["warpfib", "check", "scenes/ci_tank.toml", "--from-bed", bed])
    assert status == 0 and "memory estimate" in printed


def test_a_run_from_a_bed_says_so_in_place_of_contact_warnings(readme_tank):
    """The README's run from its bed prints one line naming the settled bed and no warning of
    particles closer than a cell to each other or a wall; the same poses as a plain start (not
    marked as a bed) do draw those warnings, so the bed's particles are in contact."""
    from warpfib.bed import on_bed

    folder, commands, results = readme_tank
    bed = commands[0][commands[0].index("--out") + 1]
    printed = results[1][1].splitlines()
    assert [line for line in printed if line.startswith("start: the settled bed")] == [
        f"start: the settled bed {bed} (4 particles, touching each other and the walls at rest)"
    ], printed
    assert not [line for line in printed if "closer than" in line], printed
    placed = on_bed(Scene.from_text(TINY.read_text()), folder / bed)
    assert placed.particles.settled and not [w for w in placed.warnings() if "closer than" in w]
    plain = dataclasses.replace(placed, particles=dataclasses.replace(placed.particles, settled=False))
    assert [w for w in plain.warnings() if "closer than" in w], plain.warnings()


def test_tiny_bed_comes_to_rest_and_stays_there(readme_tank, tmp_path):
    """The README's bed is declared at rest only with every criterion met, recomputed here from
    the series; the bodies lie in two layers on the floor; one more window of steps moves them
    by less than the criteria allow; the same command on the bed at rest runs nothing."""
    folder, commands, results = readme_tank
    status, printed = results[0]
    out = folder / commands[0][commands[0].index("--out") + 1]
    assert status == 0
    scene = bed_scene(Scene.load(TINY))
    d, bound, window = scene.particles.diameter, scene.settling_velocity(), window_steps(scene)
    assert window == 500 and start_drop(scene) == pytest.approx(9.0 - 0.5 * d)
    steps, x, speed = _series(out)
    end = steps[-1]
    mean_range, top_range, farthest = _window(steps, x, end - window, d)
    print(
        f"at rest at step {end}: mean height range {mean_range:.2e} d, top {top_range:.2e} d, farthest "
        f"{farthest:.3g} cells over {window} steps ({100 * farthest / window / bound:.3g} % of the bound "
        f"{bound:.4g}); speeds now up to {100 * speed[-1].max() / bound:.3g} %; centres {np.round(x[-1, :, 2], 3)}"
    )
    assert end >= (9.0 - 0.5 * d) / bound and end > window
    assert mean_range < STILL and top_range < STILL and farthest < REST * bound * window
    assert x[0, :, 2].max() - x[-1, :, 2].max() > 0.5  # the upper layer fell onto the lower one
    assert np.all(x[-1, :, 2] > 0.5 * d) and np.all(x[-1, :, 2] < 2 * d)  # two layers of d = 4 on the floor
    verdict = printed.split(f"the bed is at rest at step {end}:")[1]
    assert verdict.count(" holds:") == 3 and "fails" not in verdict
    assert f"the mean centre height varied by {mean_range:.3g} d" in verdict
    assert f"no centre got farther than {farthest:.3g} cells" in verdict
    bed = read_checkpoint(out / BED_FILE)
    assert bed.step == end and np.array_equal(bed.state["bodies/position"], x[-1])

    assert run_in(folder, commands[0])[0] == 0  # at rest already: nothing runs
    assert read_checkpoint(out / CHECKPOINT_FILE).step == end

    later = tmp_path / "later"
    shutil.copytree(out, later)
    resume(later, steps=end + window, progress=False)
    steps, x, _ = _series(later)
    moved = _window(steps, x, end, d)
    print(
        f"one window on: the mean height varies by {moved[0]:.2e} d, the top by {moved[1]:.2e} d; "
        f"no centre moves farther than {moved[2]:.3g} cells"
    )
    assert moved[0] < STILL and moved[1] < STILL and moved[2] < REST * bound * window


def test_a_short_budget_is_not_rest_and_the_next_call_continues_bit_identically(tmp_path, capsys):
    """--steps 300 runs 300 steps, short of the fall time (379): not at rest, exit NOT_SETTLED
    with the numbers and the command to call again, no bed file, refused by --from-bed. A second
    --steps 300 continues from step 300 (the first call's rows kept) to 600, still falling, and
    ends bit-identical to one call of --steps 600."""
    legs, whole = tmp_path / "legs", tmp_path / "whole"
    assert _bed(legs, "--steps", "300") == NOT_SETTLED
    captured = capsys.readouterr()
    assert "fallen fails: step 300, at least 379 needed" in captured.out
    assert "call again" in captured.err and f"warpfib bed {TINY} --out {legs}" in captured.err
    assert not (legs / BED_FILE).exists() and not rest_of(bed_scene(Scene.load(TINY)), legs).holds
    first = _series(legs)
    assert (
        main(["run", str(TINY), "--from-bed", str(legs), "--device", "cpu", "--quiet", "--out", str(tmp_path / "r")])
        == 2
    )
    assert "has not come to rest" in capsys.readouterr().err

    assert _bed(legs, "--steps", "300") == NOT_SETTLED
    assert re.search(
        r"stationary fails: over the last 500 steps the mean centre height varied by 0\.\d+ d", capsys.readouterr().out
    )
    steps, x, _ = _series(legs)
    assert list(steps) == [0, 100, 200, 300, 400, 500, 600]
    assert np.array_equal(x[:4], first[1])  # continued, not restarted

    assert _bed(whole, "--steps", "600") == NOT_SETTLED
    a, b = read_checkpoint(legs / CHECKPOINT_FILE), read_checkpoint(whole / CHECKPOINT_FILE)
    assert a.step == b.step == 600 and a.state.keys() == b.state.keys()
    for name in a.state:
        assert np.array_equal(a.state[name], b.state[name]), name


def test_the_start_is_slow_but_not_rest_and_another_scene_is_not_continued(tmp_path, capsys):
    """After one step at nu = 0.033 every body is slow (under 1 % of the Stokes bound: it has
    barely started falling), yet the bed is not at rest; the bed directory of one scene is not
    continued with another."""
    out, thinner = tmp_path / "bed", "fluid.tau=0.6"
    assert _bed(out, "--steps", "1", "--set", thinner) == NOT_SETTLED
    scene = bed_scene(Scene.load(TINY, [thinner]))
    _, _, speed = _series(out)
    with capsys.disabled():
        print(f"after one step: speeds up to {100 * speed[-1].max() / scene.settling_velocity():.3g} % of the bound")
    assert speed[-1].max() < REST * scene.settling_velocity()
    rest = rest_of(scene, out)
    assert not rest.fallen and not rest.stationary and not rest.slow and not rest.holds
    assert f"--set={thinner}" in capsys.readouterr().err  # the command to call again
    assert _bed(out, "--steps", "1") == 2
    assert "holds the bed of another scene" in capsys.readouterr().err
    assert read_checkpoint(out / CHECKPOINT_FILE).step == 1
