"""`warpfib bed`: the rest criteria, the budget of a call and the continuation of the next, and
the README's tiny tank path run as written.

The tiny tank is scenes/ci_tank.toml (four d = 4 cylinders in two crossed layers, 16^3): the
Stokes settling bound is 0.0185 cells a step, so the upper layer (centres at z = 9) needs at
least 379 steps to fall to d/2 above the floor, and the window is 500 steps (two diameters at
the bound, in whole output intervals of 100).
"""

import re
import shlex
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from warpfib.bed import BED_FILE, REST, STILL, bed_scene, rest_of, start_drop, window_steps
from warpfib.cli import NOT_SETTLED, main
from warpfib.io.checkpoint import read_checkpoint
from warpfib.run import CHECKPOINT_FILE, SERIES_FILE, resume
from warpfib.scene import Scene

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "scenes" / "ci_tank.toml"


def _bed(out, *options) -> int:
    return main(["bed", str(TINY), "--out", str(out), "--device", "cpu", "--quiet", *options])


def _heights(out) -> tuple:
    with h5py.File(Path(out) / SERIES_FILE, "r") as f:
        return f["series/step"][:], f["series/position"][:, :, 2], np.linalg.norm(f["series/velocity"][:], axis=-1)


def test_tiny_bed_comes_to_rest_and_stays_there(tmp_path, capsys):
    """The bed is declared at rest only with every criterion met, recomputed here from the
    series; the bodies lie in two layers on the floor; one more window of steps moves the
    heights by less than STILL d; a call on the bed at rest runs nothing."""
    out = tmp_path / "bed"
    assert _bed(out) == 0
    printed = capsys.readouterr().out
    scene = bed_scene(Scene.load(TINY))
    d, bound, window = scene.particles.diameter, scene.settling_velocity(), window_steps(scene)
    assert window == 500 and start_drop(scene) == pytest.approx(9.0 - 0.5 * d)
    steps, z, speed = _heights(out)
    end = steps[-1]
    last = steps >= end - window
    mean_range, top_range = np.ptp(z[last].mean(axis=1)) / d, np.ptp(z[last].max(axis=1)) / d
    fastest = speed[-1].max() / bound
    print(f"at rest at step {end}: mean height range {mean_range:.4f} d, top {top_range:.4f} d over {window} steps, "
          f"fastest {100 * fastest:.3f} % of the bound {bound:.4g}; centres {np.round(z[-1], 3)}")  # fmt: skip
    assert end >= (9.0 - 0.5 * d) / bound and end > window
    assert mean_range < STILL and top_range < STILL and fastest < REST
    assert z[0].max() - z[-1].max() > 0.5  # the upper layer fell onto the lower one
    assert np.all(z[-1] > 0.5 * d) and np.all(z[-1] < 2 * d)  # two layers of d = 4 on the floor
    verdict = printed.split(f"the bed is at rest at step {end}:")[1]
    assert verdict.count(" holds:") == 3 and "fails" not in verdict
    assert f"the fastest body at {100 * fastest:.3g} %" in verdict
    assert f"the mean centre height varied by {mean_range:.3g} d" in verdict
    bed = read_checkpoint(out / BED_FILE)
    assert bed.step == end and np.array_equal(bed.state["bodies/position"][:, 2], z[-1])

    assert _bed(out) == 0  # at rest already: nothing runs
    assert read_checkpoint(out / CHECKPOINT_FILE).step == end

    later = tmp_path / "later"
    shutil.copytree(out, later)
    resume(later, "cpu", steps=end + window, progress=False)
    steps, z, _ = _heights(later)
    after = steps >= end
    moved = np.ptp(z[after].mean(axis=1)) / d, np.ptp(z[after].max(axis=1)) / d
    print(f"one window on: the mean height varies by {moved[0]:.2e} d, the top by {moved[1]:.2e} d")
    assert max(moved) < STILL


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
    first = _heights(legs)
    assert main(["run", str(TINY), "--from-bed", str(legs), "--device", "cpu", "--quiet", "--out", str(tmp_path / "r")]) == 2
    assert "has not come to rest" in capsys.readouterr().err

    assert _bed(legs, "--steps", "300") == NOT_SETTLED
    assert re.search(r"stationary fails: over the last 500 steps the mean centre height varied by 0\.\d+ d",
                     capsys.readouterr().out)  # fmt: skip
    steps, z, _ = _heights(legs)
    assert list(steps) == [0, 100, 200, 300, 400, 500, 600]
    assert np.array_equal(z[:4], first[1])  # continued, not restarted

    assert _bed(whole, "--steps", "600") == NOT_SETTLED
    a, b = read_checkpoint(legs / CHECKPOINT_FILE), read_checkpoint(whole / CHECKPOINT_FILE)
    assert a.step == b.step == 600 and a.state.keys() == b.state.keys()
    for name in a.state:
        assert np.array_equal(a.state[name], b.state[name]), name


def test_the_start_is_slow_but_not_rest_and_another_scene_is_not_continued(tmp_path, capsys):
    """After one step at nu = 0.033 every body is slow (0.7 % of the Stokes bound: it has barely
    started falling), yet the bed is not at rest; the bed directory of one scene is not
    continued with another."""
    out, thinner = tmp_path / "bed", "fluid.tau=0.6"
    assert _bed(out, "--steps", "1", "--set", thinner) == NOT_SETTLED
    rest = rest_of(bed_scene(Scene.load(TINY, [thinner])), out)
    assert rest.slow and not rest.fallen and not rest.stationary and not rest.holds
    assert f"--set={thinner}" in capsys.readouterr().err  # the command to call again
    assert _bed(out, "--steps", "1") == 2
    assert "holds the bed of another scene" in capsys.readouterr().err
    assert read_checkpoint(out / CHECKPOINT_FILE).step == 1


def _readme_tiny_tank() -> list:
    """The command lines of the README's tiny tank block (the one that settles ci_tank's bed)."""
    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"^```\n(.*?)^```", readme, flags=re.M | re.S)
    block = next(b for b in blocks if "warpfib bed scenes/ci_tank.toml" in b)
    return [shlex.split(line, comments=True) for line in block.splitlines() if line.strip()]


def test_readme_tiny_tank_path_runs_as_written(tmp_path, monkeypatch):
    """bed, run from it (flexible), plot: each command exits 0, in a working directory holding
    the scenes, as the README's block has them."""
    commands = _readme_tiny_tank()
    assert [c[:2] for c in commands] == [["warpfib", "bed"], ["warpfib", "run"], ["warpfib", "plot"]]
    assert "particles.rigid=false" in commands[1]
    (tmp_path / "scenes").symlink_to(ROOT / "scenes")
    monkeypatch.chdir(tmp_path)
    for command in commands:
        assert main(command[1:]) == 0, shlex.join(command)
    bed, run = Path(commands[0][commands[0].index("--out") + 1]), Path(commands[2][2])
    assert (bed / BED_FILE).is_file()
    assert {p.name for p in (run / "plots").iterdir()} >= {"tank_height_deflection.png", "tank_power_number.png"}
    with h5py.File(run / SERIES_FILE, "r") as f:
        assert "deflection" in f["series"] and np.isfinite(f["series/power_number"][1:]).all()
