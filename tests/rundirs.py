"""Helpers of the run-directory tests: a tiny scene, `warpfib` in a subprocess, run comparisons."""

import hashlib
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np

from warpfib.io.checkpoint import read_checkpoint

# One rigid d = 4 cylinder settling in a closed 16 x 10 x 16 box (2560 cells): a step is mostly
# launch overhead, so a run is as cheap as runs get; outputs every 5 steps, checkpoints every 10,
# so a good part of a run's time is spent writing files.
TINY = """
[domain]
size = [16, 10, 16]
faces = { x = "wall", y = "wall", z = "wall" }
[fluid]
tau = 0.75
[groups]
Ar = 4.15
[particles]
shape = "cylinder"
diameter = 4
aspect = 3
gamma = 1.25
[[particles.list]]
position = [8.0, 5.0, 10.0]
axis = [1.0, 0.0, 0.0]
[output]
interval = 5
checkpoint = 10
[run]
steps = 6000
"""

# One flexible fiber of 3 segments that can break (break_strain 0.3, which it never reaches in
# still liquid): the scene of the tests of a breaking run's outputs.
BREAKING_ROD = """
[domain]
size = [16, 10, 16]
[fluid]
tau = 0.75
[particles]
shape = "cylinder"
diameter = 2
aspect = 4
rigid = false
bending_stiffness = 50.0
segments = 3
break_strain = 0.3
[[particles.list]]
position = [8.0, 5.0, 8.0]
axis = [1.0, 0.0, 0.0]
[output]
interval = 5
checkpoint = 10
[run]
steps = 20
"""


def tiny_scene_file(folder: Path, **replace) -> Path:
    """TINY written to folder/tiny.toml, with `key = value` lines replaced (steps=300, ...)."""
    text = TINY
    for key, value in replace.items():
        start = text.index(f"\n{key} = ") + 1
        end = text.index("\n", start)
        text = text[:start] + f"{key} = {value}" + text[end:]
    path = folder / "tiny.toml"
    path.write_text(text)
    return path


def warpfib(*args) -> subprocess.Popen:
    """`warpfib ARGS` in a new process, stdout and stderr captured."""
    cmd = [sys.executable, "-m", "warpfib.cli", *map(str, args)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(condition, timeout=120.0, what="the condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def rows(out: Path) -> int:
    """Rows of a run's series as a plain reader sees them now (0 if it cannot be opened yet)."""
    try:
        with h5py.File(out / "series.h5", "r") as f:
            return len(f["series/step"]) if "series/step" in f else 0
    except (OSError, KeyError):
        return 0


def digests(folder: Path) -> dict:
    """SHA-256 of every file under `folder`, by relative path."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def series(out: Path) -> dict:
    with h5py.File(out / "series.h5", "r") as f:
        return {name: data[:] for name, data in f["series"].items()}


def frames(out: Path) -> dict:
    """Time code -> the cylinder mesh points of a run's stage (of a run whose fibers break: its
    body slots' meshes' points, one after another)."""
    from pxr import Usd, UsdGeom

    from warpfib.io.usd import BODIES

    stage = Usd.Stage.Open(str(out / "playback.usd"))
    cylinders = stage.GetPrimAtPath("/World/Particles/Cylinders")
    meshes = [cylinders] if cylinders else stage.GetPrimAtPath(BODIES).GetChildren()
    points = {}
    for mesh in meshes:
        attribute = UsdGeom.Mesh(mesh).GetPointsAttr()
        for code in attribute.GetTimeSamples():
            points.setdefault(code, []).append(np.array(attribute.Get(code)))
    return {code: np.concatenate(parts) for code, parts in points.items()}


def assert_prefix(part: dict, whole: dict, what: str):
    """Every array of `part` is the start of the same array of `whole`, bit for bit."""
    assert part.keys() == whole.keys(), what
    for name in part:
        n = len(part[name])
        np.testing.assert_array_equal(part[name], whole[name][:n], err_msg=f"{what}: {name}")


def assert_same_run(a: Path, b: Path):
    """Checkpoint, series and stage of two run directories agree bit for bit."""
    first, second = read_checkpoint(a / "checkpoint.h5"), read_checkpoint(b / "checkpoint.h5")
    assert (first.step, first.rows, first.last_output, first.target) == (
        second.step,
        second.rows,
        second.last_output,
        second.target,
    )
    assert first.state.keys() == second.state.keys()
    for name in first.state:
        np.testing.assert_array_equal(first.state[name], second.state[name], err_msg=name)
    sa, sb = series(a), series(b)
    assert len(sa["step"]) == len(sb["step"])
    assert_prefix(sa, sb, "series")
    assert (a / "playback.usd").is_file() == (b / "playback.usd").is_file()
    if (a / "playback.usd").is_file():  # not written where usd-core is missing
        fa, fb = frames(a), frames(b)
        assert list(fa) == list(fb)
        for code in fa:
            np.testing.assert_array_equal(fa[code], fb[code], err_msg=f"frame {code}")
