"""Run directories: checkpoints and bit-identical resume, signals, killed runs, plots."""

import hashlib
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np

from warpfib.cli import main
from warpfib.io.checkpoint import read_checkpoint
from warpfib.run import resume, run
from warpfib.scene import Scene

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "ci_settling.toml"


def short_scene(steps, interval=50):
    text = SCENE.read_text().replace("interval = 100", f"interval = {interval}").replace("steps = 300", f"steps = {steps}")
    return Scene.from_text(text, name="short")


def test_resume_drops_the_frames_after_its_checkpoint(tmp_path):
    """A leg that ran past its last checkpoint (killed) is replaced from the checkpoint on."""
    from pxr import Usd, UsdGeom

    out = tmp_path / "run"
    run(short_scene(200), "cpu", out, steps=100, progress=False)
    at_100 = (out / "checkpoint.h5").read_bytes()
    resume(out, "cpu", progress=False)  # frames and series to step 200
    (out / "checkpoint.h5").write_bytes(at_100)  # as if killed after step 200 with the checkpoint at 100
    resume(out, "cpu", steps=150, progress=False)
    stage = Usd.Stage.Open(str(out / "playback.usd"))
    points = UsdGeom.Mesh.Get(stage, "/World/Particles/Cylinders").GetPointsAttr()
    assert points.GetTimeSamples() == [0.0, 50.0, 100.0, 150.0]
    with h5py.File(out / "series.h5") as f:
        assert list(f["series/step"][:]) == [0, 50, 100, 150]


def test_checkpoint_resume_is_bit_identical(device, tmp_path):
    straight = tmp_path / "straight"
    run(short_scene(200), device, straight, progress=False)
    split = tmp_path / "split"
    run(short_scene(200), device, split, steps=100, progress=False)
    resume(split, device, progress=False)
    _, step_a, a = read_checkpoint(straight / "checkpoint.h5")
    _, step_b, b = read_checkpoint(split / "checkpoint.h5")
    assert step_a == step_b == 200
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    with h5py.File(straight / "series.h5") as fa, h5py.File(split / "series.h5") as fb:
        np.testing.assert_array_equal(fa["series/step"][:], fb["series/step"][:])
        np.testing.assert_array_equal(fa["series/position"][:], fb["series/position"][:])
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(split / "playback.usd"))  # held: prims expire with their stage
    points = UsdGeom.Mesh.Get(stage, "/World/Particles/Cylinders").GetPointsAttr()
    assert points.GetTimeSamples() == [0.0, 50.0, 100.0, 150.0, 200.0]  # one stage, every frame once


def _digests(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def test_bad_checkpoints_are_refused_and_leave_the_run_alone(device, tmp_path, capsys):
    out = tmp_path / "run"
    run(short_scene(100), device, out, progress=False)
    checkpoint = out / "checkpoint.h5"
    good = checkpoint.read_bytes()

    checkpoint.write_bytes(good[: len(good) // 2])  # truncated
    before = _digests(out)
    assert main(["resume", str(out), "--device", device, "--steps", "150", "--quiet"]) == 2
    assert "truncated or corrupted" in capsys.readouterr().err
    assert _digests(out) == before

    checkpoint.write_bytes(good)
    with h5py.File(checkpoint, "r+") as f:  # flip one value of the populations
        data = f["fluid/populations"]
        data[0, 0, 0, 0] = data[0, 0, 0, 0] + 1
    before = _digests(out)
    assert main(["resume", str(out), "--device", device, "--steps", "150", "--quiet"]) == 2
    assert "fluid/populations is corrupted" in capsys.readouterr().err
    assert _digests(out) == before

    checkpoint.write_bytes(good)
    (out / "scene.toml").write_text((out / "scene.toml").read_text().replace("gamma = 1.25", "gamma = 1.5"))
    before = _digests(out)
    assert main(["resume", str(out), "--device", device, "--steps", "150", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "differs from the scene in the checkpoint" in err and "gamma = 1.5" in err
    assert _digests(out) == before


def _start(tmp_path, device, steps=100_000):
    scene = tmp_path / "long.toml"
    scene.write_text(SCENE.read_text().replace("steps = 300", f"steps = {steps}").replace("interval = 100", "interval = 20"))
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "warpfib.cli", "run", str(scene), "--device", device, "--out", str(out), "--quiet"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), out


def _wait_for_rows(out: Path, rows: int, timeout=120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with h5py.File(out / "series.h5", "r", locking=False) as f:
                if f["series/step"].shape[0] >= rows:
                    return
        except (OSError, KeyError):
            pass
        time.sleep(0.2)
    raise AssertionError(f"the run wrote fewer than {rows} rows in {timeout} s")


def test_sigint_writes_a_checkpoint_and_says_how_to_resume(device, tmp_path):
    proc, out = _start(tmp_path, device)
    _wait_for_rows(out, 3)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert f"warpfib resume {out}" in stdout
    _, step, state = read_checkpoint(out / "checkpoint.h5")
    assert step >= 40 and "fluid/populations" in state


def test_killed_run_leaves_a_readable_series(device, tmp_path):
    proc, out = _start(tmp_path, device)
    _wait_for_rows(out, 4)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    with h5py.File(out / "series.h5", "r") as f:
        steps = f["series/step"][:]
        assert len(steps) >= 4
        np.testing.assert_array_equal(steps, 20 * np.arange(len(steps)))
        assert f["series/position"].shape[0] == len(steps)
    from pxr import Usd

    stage = Usd.Stage.Open(str(out / "playback.usd"))
    assert stage.GetEndTimeCode() >= 60


def test_plot_writes_pngs(device, tmp_path):
    out = tmp_path / "run"
    run(short_scene(100), device, out, progress=False)
    assert main(["plot", str(out)]) == 0
    for name in ("settling_reynolds.png", "height.png"):
        png = out / "plots" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
