"""Faults a run must survive: kill -9 and Ctrl-C at random instants, a full disk, tampered files.

The two chains are one run directory each, stopped 20 times at instants drawn with a fixed
seed: a third of them while a file is being written (the test watches for the temporary file
and strikes then), the rest at random delays after the run starts writing or, before that,
while it starts up. kill -9 strikes processes of their own; Ctrl-C is sent from a thread to a
`warpfib` run in the test's process (the same handler and loop, without a process start-up
per stop; tests/test_outputs.py sends SIGINT and SIGTERM to processes). After every stop the directory must pass resume's own consistency check and
its series and stage must be prefixes of the uninterrupted run's; at the end the resumed chain
must equal the uninterrupted run bit for bit.
"""

import contextlib
import errno
import os
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from rundirs import assert_prefix, assert_same_run, digests, frames, series, tiny_scene_file, warpfib

import warpfib.run as run_module
from warpfib.cli import main
from warpfib.io.atomic import OutputError, is_temporary
from warpfib.io.checkpoint import read_checkpoint
from warpfib.run import check_run_directory, run
from warpfib.scene import Scene
from warpfib.stop import StopRequest

STOPS = 20
REAL_FSYNC = os.fsync
CHECKPOINT_EVERY = 10  # steps, as in rundirs.TINY


def _snapshot(out: Path) -> dict:
    """Path -> modification time of the files of a run directory (as far as they stay put)."""
    found = {}
    for folder in (out, out / "series.d", out / "playback.d"):
        try:
            with os.scandir(folder) as entries:
                for entry in entries:
                    found[Path(entry.path)] = entry.stat().st_mtime_ns
        except FileNotFoundError:  # removed while it was listed: a writer renamed it away
            pass
    return found


def _temporary_present(out: Path) -> bool:
    return any(is_temporary(p) for p in _snapshot(out))


def _writing(out: Path, before: dict) -> bool:
    """A temporary file is there that was not there (or not so) at `before`: a write under way."""
    return any(is_temporary(p) and before.get(p) != t for p, t in _snapshot(out).items())


def _poll(condition, running, timeout=60.0):
    deadline = time.monotonic() + timeout
    while not condition():
        if not running() or time.monotonic() > deadline:
            return False
        time.sleep(0.0005)
    return True


def _wait_for_an_instant(out: Path, kind: str, rng, running):
    """Return at an instant of the given kind: "write" while a file of the run is being
    written, "delay" some time after the run began to write, "early" before that."""
    if kind == "early":
        time.sleep(rng.uniform(0.0, 0.3))
        return
    before = _snapshot(out)
    _poll(lambda: _snapshot(out) != before, running)
    time.sleep(rng.uniform(0.0, 0.6 if kind == "delay" else 0.2))
    if kind == "write":
        _poll(lambda: _temporary_present(out), running)


def _killed_leg(args, out: Path, kind: str, rng) -> str:
    """`warpfib ARGS` in a process killed with SIGKILL (an "early" kill strikes while it starts up)."""
    before = _snapshot(out)
    proc = warpfib(*args)
    if kind == "early":
        time.sleep(rng.uniform(0.05, 1.0))  # start-up, checks, set-up
    else:
        _wait_for_an_instant(out, kind, rng, lambda: proc.poll() is None)
    struck = "during a write" if _writing(out, before) else kind
    proc.kill()
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == -signal.SIGKILL, stderr
    return struck


def _stop_request_is_in_charge() -> bool:
    return isinstance(getattr(signal.getsignal(signal.SIGINT), "__self__", None), StopRequest)


def _interrupted_leg(args, out: Path, kind: str, rng, capsys) -> str:
    """`warpfib ARGS` in this process, sent SIGINT from a thread once warpfib holds the signals
    (the same handler and loop as in a process of its own, without its start-up)."""
    struck, before = [], _snapshot(out)

    def strike():
        _poll(_stop_request_is_in_charge, lambda: True)
        _wait_for_an_instant(out, kind, rng, lambda: True)
        struck.append("during a write" if _writing(out, before) else kind)
        os.kill(os.getpid(), signal.SIGINT)

    thread = threading.Thread(target=strike)
    thread.start()
    status = main([*map(str, args)])
    thread.join()
    assert status == 130, capsys.readouterr().err
    assert f"continue with: warpfib resume {out}" in capsys.readouterr().out
    return struck[0]


def _chain(tmp_path: Path, leg, seed: int) -> str:
    """Stop one run STOPS times with `leg`, checking the directory after each stop; then finish
    it and compare with the uninterrupted run. Returns what it did."""
    scene_file = tiny_scene_file(tmp_path, steps=100_000)
    out = tmp_path / "run"
    rng = np.random.default_rng(seed)
    kinds = rng.permutation(["write"] * 7 + ["delay"] * 9 + ["early"] * 4)
    snapshots, struck = [], []

    def args(*more):
        started = (out / "checkpoint.h5").is_file()
        return ("resume", out, *more) if started else ("run", scene_file, "--out", out, "--overwrite", *more)

    for kind in kinds:
        struck.append(leg(args("--device", "cpu", "--quiet"), out, kind, rng))
        if not (out / "checkpoint.h5").is_file():
            assert leg is _killed_leg, "only a run killed while it sets up has no checkpoint"
            continue
        checkpoint, _ = check_run_directory(out)  # what resume checks: all files there and agreeing
        rows, stage = series(out), frames(out)
        written = len(rows.get("step", ()))  # no datasets before the first row
        # every output up to the checkpoint is there; past it either may hold more (a resume cuts
        # the series back, then the stage; a leg writes a row, then its frame)
        assert checkpoint.rows <= written and checkpoint.rows <= len(stage)
        if written:
            snapshots.append((rows, stage))
    reached = read_checkpoint(out / "checkpoint.h5").step if (out / "checkpoint.h5").is_file() else 0
    finish = CHECKPOINT_EVERY * (reached // CHECKPOINT_EVERY + 2)
    assert main([*map(str, args("--steps", finish, "--device", "cpu", "--quiet"))]) == 0
    reference = tmp_path / "reference"
    run(Scene.from_text(scene_file.read_text(), name="tiny"), "cpu", reference, steps=finish, progress=False)
    assert_same_run(out, reference)
    whole_rows, whole_stage = series(reference), frames(reference)
    for rows, stage in snapshots:
        assert_prefix(rows, whole_rows, "series after a stop")
        assert list(stage) == list(whole_stage)[: len(stage)]
        for time_code, points in stage.items():
            np.testing.assert_array_equal(points, whole_stage[time_code])
    return f"{STOPS} stops, {struck.count('during a write')} during a write, finished at step {finish}"


def test_kill_9_at_any_instant_leaves_readable_files_and_resumes_bit_identically(tmp_path):
    print(f"\nkill -9: {_chain(tmp_path, _killed_leg, seed=9)}")


def test_ctrl_c_at_any_instant_checkpoints_a_whole_step_and_resumes_bit_identically(tmp_path, capsys):
    done = _chain(tmp_path, lambda *a: _interrupted_leg(*a, capsys), seed=2)
    with capsys.disabled():
        print(f"\nCtrl-C: {done}")


def _no_space_at(call: int):
    """os.fsync that fails like a full disk on its `call`-th use (the atomic writes sync every file)."""
    real, count = os.fsync, [0]

    def fsync(fd):
        count[0] += 1
        if count[0] == call:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    return fsync


def test_a_disk_that_fills_up_stops_the_run_cleanly_and_it_resumes(tmp_path, monkeypatch, capsys):
    scene_file = tiny_scene_file(tmp_path, steps=60)
    reference = tmp_path / "reference"
    run(Scene.from_text(scene_file.read_text(), name="tiny"), "cpu", reference, progress=False)
    out = tmp_path / "run"
    args = ["run", str(scene_file), "--out", str(out), "--device", "cpu", "--quiet"]
    monkeypatch.setattr(os, "fsync", _no_space_at(1))  # scene.toml: before the run starts
    assert main(args) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "No space left on device" in err[0] and "scene.toml" in err[0]
    monkeypatch.setattr(os, "fsync", _no_space_at(40))  # mid-run, some output or checkpoint
    assert main([*args, "--overwrite"]) == 3
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "No space left on device" in err[0] and "stopped at step" in err[0]
    assert not [p for p in out.rglob("*") if is_temporary(p)]
    check_run_directory(out)  # nothing corrupted: resume's checks pass
    monkeypatch.setattr(os, "fsync", _no_space_at(1))  # still full: resume stops at its first write
    assert main(["resume", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "No space left on device" in err[0] and "before it started" in err[0]
    check_run_directory(out)
    monkeypatch.undo()  # space is back
    assert main(["resume", str(out), "--quiet"]) == 0
    assert_same_run(out, reference)


def _damage_tail(path: Path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 4096])


def _edit_attribute(name, value):
    def edit(out: Path):
        with h5py.File(out / "checkpoint.h5", "r+") as f:
            f.attrs[name] = value

    return edit


def _delete_dataset(name):
    def edit(out: Path):
        with h5py.File(out / "checkpoint.h5", "r+") as f:
            assert name in f
            del f[name]

    return edit


def _replace_checkpoint(out: Path, make):
    (out / "checkpoint.h5").unlink()
    make(out / "checkpoint.h5")


def _other_scene_checkpoint(out: Path):
    """The checkpoint of the same scene with another density ratio, its scene.toml kept."""
    other = out.parent / "other"
    text = (out / "scene.toml").read_text().replace("gamma = 1.25", "gamma = 1.5")
    run(Scene.from_text(text, name="other"), "cpu", other, progress=False)
    shutil.copy(other / "checkpoint.h5", out / "checkpoint.h5")


def _edit_series_value(out: Path):
    with h5py.File(out / "series.d" / "000000.h5", "r+") as f:
        f["position"][3] += np.float32(0.5)


def _frame_points(clip: Path, time: float) -> np.ndarray:
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(clip))
    return np.asarray(layer.QueryTimeSample("/World/Particles/Cylinders.points", time))


def _edit_frame(out: Path):
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(out / "playback.d" / "000000.usd"))
    points = _frame_points(out / "playback.d" / "000000.usd", 20.0)
    layer.SetTimeSample("/World/Particles/Cylinders.points", 20.0, _vec3f_array(points + np.float32(0.25)))
    layer.Save()


def _vec3f_array(points: np.ndarray):
    from pxr import Vt

    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points, dtype=np.float32))


def _flip_a_frame_byte(out: Path):
    """One byte of frame 20's mesh points flipped where the clip stores them (the clip still opens)."""
    clip = out / "playback.d" / "000000.usd"
    data = bytearray(clip.read_bytes())
    at = data.find(_frame_points(clip, 20.0).astype(np.float32).tobytes())
    assert at > 0, "frame 20's points stored as they are"
    data[at + 4 * 3 * 7] ^= 0x01  # the lowest mantissa byte of a point's x
    clip.write_bytes(bytes(data))


def _other_run_playback(out: Path):
    """The stage of the same scene with another density ratio copied over the run's."""
    other = out.parent / "other"
    text = (out / "scene.toml").read_text().replace("gamma = 1.25", "gamma = 1.5")
    run(Scene.from_text(text, name="other"), "cpu", other, progress=False)
    shutil.rmtree(out / "playback.d")
    shutil.copytree(other / "playback.d", out / "playback.d")
    shutil.copy(other / "playback.usd", out / "playback.usd")


TAMPERED = {
    "step moved ahead": (_edit_attribute("step", 160), "altered"),
    "step negative": (_edit_attribute("step", -5), "altered"),
    "target edited": (_edit_attribute("target", 10), "altered"),
    "optional dataset deleted": (_delete_dataset("coupling/inside_linear"), "altered"),
    "populations deleted": (_delete_dataset("fluid/populations"), "altered"),
    "damaged tail": (lambda out: _damage_tail(out / "checkpoint.h5"), "cannot be read as a checkpoint"),
    "checkpoint of another scene": (_other_scene_checkpoint, "differs from the scene in the checkpoint"),
    "scene.toml edited": (
        lambda out: (out / "scene.toml").write_text((out / "scene.toml").read_text() + "# x\n"),
        "differs from the scene in the checkpoint",
    ),
    "scene.toml deleted": (lambda out: (out / "scene.toml").unlink(), "scene.toml is missing"),
    "checkpoint deleted": (lambda out: (out / "checkpoint.h5").unlink(), "checkpoint.h5 is missing, so"),
    "checkpoint a folder": (lambda out: _replace_checkpoint(out, Path.mkdir), "checkpoint.h5 is not a file"),
    "checkpoint a broken link": (
        lambda out: _replace_checkpoint(out, lambda path: path.symlink_to(out / "gone.h5")),
        "checkpoint.h5 is a broken link",
    ),
    "scene.toml not UTF-8": (
        lambda out: (out / "scene.toml").write_bytes(b"\xff" + (out / "scene.toml").read_bytes()),
        "scene.toml is not UTF-8 text (byte 0",
    ),
    "series deleted": (lambda out: (out / "series.h5").unlink(), "series.h5 is missing"),
    "series truncated": (lambda out: _damage_tail(out / "series.h5"), "series.h5 cannot be read"),
    "series block deleted": (lambda out: (out / "series.d" / "000000.h5").unlink(), "000000.h5 is missing"),
    "series block truncated": (lambda out: _damage_tail(out / "series.d" / "000000.h5"), "000000.h5 cannot be read"),
    "stage deleted": (lambda out: (out / "playback.usd").unlink(), "playback.usd is missing"),
    "stage truncated": (lambda out: _damage_tail(out / "playback.usd"), "playback.usd is missing or does not open"),
    "stage clip deleted": (lambda out: (out / "playback.d" / "000000.usd").unlink(), "000000.usd is missing"),
    "series value edited": (_edit_series_value, "series.d/000000.h5 differs from the rows the run wrote"),
    "stage frame edited": (_edit_frame, "playback.d/000000.usd differs from the frames the run wrote"),
    "stage byte flipped": (_flip_a_frame_byte, "playback.d/000000.usd differs from the frames the run wrote"),
    "another run's stage": (_other_run_playback, "playback.d/000000.usd differs from the frames the run wrote"),
}


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tampered") / "run"
    scene_file = tiny_scene_file(out.parent, steps=40)
    run(Scene.from_text(scene_file.read_text(), name="tiny"), "cpu", out, progress=False)
    return out


@pytest.mark.parametrize("case", TAMPERED)
def test_a_tampered_run_directory_is_refused_and_left_as_it_is(case, finished_run, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    tamper, message = TAMPERED[case]
    tamper(out)
    before = digests(out)
    capsys.readouterr()
    assert main(["resume", str(out), "--steps", "60", "--quiet"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and message in err[0], err
    assert "--overwrite" not in err[0], "advice that would delete the outputs"
    assert digests(out) == before


def test_an_untouched_copy_of_that_run_resumes(finished_run, tmp_path):
    """The control of the tampering tests: the same directory, untouched, is accepted."""
    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    assert main(["resume", str(out), "--steps", "60", "--quiet"]) == 0
    assert read_checkpoint(out / "checkpoint.h5").step == 60


def _hdf5_fails_at(call: int, monkeypatch):
    """h5py's create_dataset raising, on its `call`-th use, the RuntimeError HDF5 gives for a
    disk that fills up while it writes (the message h5py passes on, errno and all)."""
    real, count = h5py.Group.create_dataset, [0]

    def create_dataset(self, *args, **kwargs):
        count[0] += 1
        if count[0] == call:
            raise RuntimeError(
                "Can't decrement id ref count (file write failed: errno = 28, "
                "error message = 'No space left on device')"
            )
        return real(self, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", create_dataset)


def test_an_hdf5_runtime_error_stops_the_run_in_one_line(tmp_path, monkeypatch, capsys):
    scene_file = tiny_scene_file(tmp_path, steps=40)
    out = tmp_path / "run"
    _hdf5_fails_at(30, monkeypatch)  # some series block or checkpoint mid-run
    assert main(["run", str(scene_file), "--out", str(out), "--device", "cpu", "--quiet"]) == 3
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "No space left on device" in err[0] and "stopped at step" in err[0], err
    assert str(out) in err[0]
    check_run_directory(out)
    monkeypatch.undo()
    assert main(["resume", str(out), "--quiet"]) == 0


def _full(fd):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _mounted_tmpfs(folder: Path, size: str) -> bool:
    folder.mkdir()
    return (
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)], capture_output=True
        ).returncode
        == 0
    )


def _fill(folder: Path, leave: int):
    """Take all but `leave` bytes of the file system under `folder`."""
    fd = os.open(folder / "filler", os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    try:
        with contextlib.suppress(OSError):
            while True:
                os.write(fd, bytes(1 << 16))
        os.ftruncate(fd, max(0, os.fstat(fd).st_size - leave))
    finally:
        os.close(fd)


def test_a_file_system_that_fills_mid_run_stops_it_in_one_line_and_resume_waits_for_space(
    tmp_path, monkeypatch, capsys
):
    """A real full disk where a tmpfs can be mounted (else the fsync injection): it fills right
    after the first checkpoint past step 0 but for two pages, so the next write, a small HDF5
    series block, fails where HDF5 writes what it had buffered, as it closes the file. The run
    stops with one line and exit 3; resume on the still-full disk, in a process of its own, with
    one line and exit 2 (no HDF5 error stack, no crash at exit); once there is room it finishes
    as if never stopped."""
    scene_file = tiny_scene_file(tmp_path, steps=40)
    reference = tmp_path / "reference"
    run(Scene.from_text(scene_file.read_text(), name="tiny"), "cpu", reference, progress=False)
    disk = tmp_path / "disk"
    mounted = _mounted_tmpfs(disk, "4m")
    out = disk / "run"
    real_write = run_module.write_checkpoint

    def filling(path, checkpoint):
        real_write(path, checkpoint)
        if checkpoint.step == 10:
            if mounted:
                _fill(disk, leave=8192)
            else:
                monkeypatch.setattr(os, "fsync", _full)

    try:
        monkeypatch.setattr(run_module, "write_checkpoint", filling)
        assert main(["run", str(scene_file), "--out", str(out), "--device", "cpu", "--quiet"]) == 3
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and "No space left on device" in err[0] and "last checkpoint is step 10" in err[0], err
        monkeypatch.setattr(run_module, "write_checkpoint", real_write)
        if mounted:
            proc = warpfib("resume", out, "--quiet")
            _, stderr = proc.communicate(timeout=120)
            status = proc.returncode
        else:
            status, stderr = main(["resume", str(out), "--quiet"]), capsys.readouterr().err
        assert status == 2, stderr
        assert len(stderr.splitlines()) == 1 and "No space left on device" in stderr, stderr
        check_run_directory(out)
        if mounted:
            (disk / "filler").unlink()
        monkeypatch.setattr(os, "fsync", REAL_FSYNC)
        assert main(["resume", str(out), "--quiet"]) == 0
        assert_same_run(out, reference)
    finally:
        if mounted:
            subprocess.run(["umount", str(disk)], check=True)


@contextlib.contextmanager
def _unwritable(path: Path):
    """`path` made immutable (chattr +i, as root) or else read-only, for the block's duration."""
    immutable = os.geteuid() == 0 and subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode == 0
    mode = path.stat().st_mode
    if not immutable:
        path.chmod(0o444)
    try:
        yield
    finally:
        if immutable:
            subprocess.run(["chattr", "-i", str(path)], check=True)
        else:
            path.chmod(mode)


@pytest.mark.parametrize(
    "name", ["checkpoint.h5", "series.h5", "series.d/000000.h5", "playback.usd", "playback.d/static.usd"]
)
def test_resume_refuses_a_file_it_cannot_write_before_it_writes_anything(name, finished_run, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    before = digests(out)
    with _unwritable(out / name):
        assert main(["resume", str(out), "--steps", "60", "--quiet"]) == 2
        assert digests(out) == before
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and f"cannot write {out / name}" in err[0] and "before it started" in err[0], err


def test_overwrite_refuses_a_file_it_cannot_remove_before_it_removes_anything(finished_run, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    scene_file = tiny_scene_file(tmp_path, steps=20)
    before = digests(out)
    with _unwritable(out / "series.d" / "000000.h5"):
        assert main(["run", str(scene_file), "--out", str(out), "--overwrite", "--device", "cpu", "--quiet"]) == 2
        assert digests(out) == before
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "series.d/000000.h5" in err[0], err


def test_a_directory_stopped_while_it_set_up_is_the_only_one_resume_says_to_overwrite(tmp_path, monkeypatch, capsys):
    """No checkpoint and no row: the advice to start again over it, which then works (the
    tampering cases above, with rows, never get it)."""
    scene_file = tiny_scene_file(tmp_path, steps=20)
    out = tmp_path / "run"
    args = ["run", str(scene_file), "--out", str(out), "--device", "cpu", "--quiet"]

    def no_space(path, checkpoint):  # the set-up's last write
        raise OutputError(path, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(run_module, "write_checkpoint", no_space)
    assert main(args) == 2
    monkeypatch.undo()
    assert (out / "series.h5").is_file() and not (out / "checkpoint.h5").exists()
    capsys.readouterr()
    assert main(["resume", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "before its first output" in err[0] and err[0].endswith(f"--out {out} --overwrite"), err
    assert main([*args, "--overwrite"]) == 0


TANK = Path(__file__).resolve().parents[1] / "scenes" / "ci_tank.toml"


def _tank_bed(path: Path) -> Path:
    """A bed file of the tiny tank made without settling it: the scene's bodies lowered onto the
    floor in their two layers (clear of the impeller, which the scene's own placement is not)."""
    from warpfib.bed import BED_FILE, bed_scene
    from warpfib.io.checkpoint import Checkpoint, write_checkpoint
    from warpfib.simulation import Simulation

    bed = bed_scene(Scene.load(TANK))
    bodies = {k: v for k, v in Simulation(bed, "cpu").state().items() if k.startswith("bodies/")}
    bodies["bodies/position"] = bodies["bodies/position"] - np.array([0.0, 0.0, 1.0]) * [[1.0], [1.0], [2.5], [2.5]]
    path.mkdir()
    write_checkpoint(path / BED_FILE, Checkpoint(bed.text, 1, 1, "cpu", 0, -1, (), bodies))
    return path


def test_a_run_from_a_bed_stopped_at_step_0_resumes_from_the_bed_bit_identically(tmp_path, monkeypatch, capsys):
    """The disk fills right after the step-0 checkpoint, so the run stops before its first row;
    the resume starts from the bed's poses that the checkpoint keeps (the scene's own placement
    is inside the impeller) and ends as the uninterrupted run, bit for bit."""
    bed = _tank_bed(tmp_path / "bed")
    run_args = ["run", str(TANK), "--from-bed", str(bed), "--device", "cpu", "--quiet", "--steps", "100", "--out"]
    assert main([*run_args, str(tmp_path / "whole")]) == 0
    real_write = run_module.write_checkpoint

    def filling(path, checkpoint):
        real_write(path, checkpoint)
        monkeypatch.setattr(os, "fsync", _full)

    monkeypatch.setattr(run_module, "write_checkpoint", filling)
    legs = tmp_path / "legs"
    assert main([*run_args, str(legs)]) == 3
    monkeypatch.undo()
    stopped = series(legs)  # every dataset, without rows
    assert read_checkpoint(legs / "checkpoint.h5").step == 0 and "position" in stopped and not len(stopped["step"])
    capsys.readouterr()
    assert main(["resume", str(legs), "--quiet"]) == 0
    assert_same_run(legs, tmp_path / "whole")
    start = series(legs)["position"][0]
    lowered = read_checkpoint(bed / "bed.h5").state["bodies/position"].astype(np.float32)
    print(f"\nrow 0 of the resumed run: centre heights {start[:, 2]} (the bed's {lowered[:, 2]}; the scene's 3.5, 9)")
    np.testing.assert_array_equal(start, lowered)


def test_a_step_0_checkpoint_without_its_start_is_refused(finished_run, tmp_path, capsys):
    """A checkpoint of step 0 without arrays (the scene text alone: a bed's poses would be lost)."""
    from dataclasses import replace

    from warpfib.io.checkpoint import write_checkpoint

    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    checkpoint = read_checkpoint(out / "checkpoint.h5")
    write_checkpoint(out / "checkpoint.h5", replace(checkpoint, step=0, rows=0, last_output=-1, state={}))
    before = digests(out)
    capsys.readouterr()
    assert main(["resume", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "start" in err[0] and "cannot be rebuilt" in err[0], err
    assert digests(out) == before


class _Killed(BaseException):
    """A stop injected between a series block's write and its index's (as kill -9 would strike)."""


def _whole_reads(out: Path) -> dict:
    """Every series dataset read whole in the three ways h5py offers; they must agree with slices."""
    with h5py.File(out / "series.h5", "r") as f:
        found = {}
        for name, data in f["series"].items():
            whole, direct = data[()], np.empty(data.shape, data.dtype)
            data.read_direct(direct)
            for other in (np.asarray(data), direct, data[: len(data)]):
                np.testing.assert_array_equal(whole, other, err_msg=name)
            found[name] = whole
    return found


@pytest.mark.parametrize("block_rows", [2, 100])
def test_series_read_whole_after_a_stop_between_block_and_index_and_after_a_resume(block_rows, tmp_path, monkeypatch):
    """For every output of a short run (5 rows; blocks of 2 rows, or one block): the run is
    stopped after the block is renamed into place and before the index is; every dataset still
    reads whole, as the rows of the index. A resume that stops before its first new row (cutting
    the series back to its checkpoint) leaves it readable whole too, and the resumed run is
    the uninterrupted one."""
    import warpfib.io.hdf5 as hdf5

    scene_file = tiny_scene_file(tmp_path, steps=20)
    scene = Scene.from_text(scene_file.read_text(), name="tiny")
    reference = tmp_path / "reference"
    run(scene, "cpu", reference, progress=False)
    row_bytes = sum(values[0].nbytes for values in series(reference).values())
    monkeypatch.setattr(hdf5, "BLOCK_BYTES", block_rows * row_bytes)
    real_index = hdf5.SeriesFile._write_index
    for stop_at in range(1, 6):  # the index writes that follow block writes: rows 1 to 5
        out, writes = tmp_path / f"stopped_{stop_at}", [0]

        def index(self, stop_at=stop_at, writes=writes):
            if self.rows and writes[0] + 1 == stop_at:
                raise _Killed
            writes[0] += bool(self.rows)
            real_index(self)

        monkeypatch.setattr(hdf5.SeriesFile, "_write_index", index)
        with pytest.raises(_Killed):
            run(scene, "cpu", out, progress=False)
        monkeypatch.setattr(hdf5.SeriesFile, "_write_index", real_index)
        held = _whole_reads(out)
        assert len(held.get("step", ())) == stop_at - 1  # no datasets before the first row
        if held:
            assert_prefix(held, series(reference), "series after the stop")
        if (out / "checkpoint.h5").is_file():
            stop = StopRequest()
            stop.signal = signal.SIGINT  # asked to stop before the resume writes a row
            with pytest.raises(run_module.Interrupted):
                run_module.resume(out, "cpu", progress=False, stop=stop)
            checkpoint = read_checkpoint(out / "checkpoint.h5")
            due = checkpoint.last_output < checkpoint.step  # step 0's row, written before the stop is looked at
            assert len(_whole_reads(out).get("step", ())) == checkpoint.rows + due
            run_module.resume(out, "cpu", progress=False)
            assert_same_run(out, reference)
            _whole_reads(out)
