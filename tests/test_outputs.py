"""Run directories: bit-identical resume, targets, units, live reading, plots, refusals, quiet runs."""

import dataclasses
import json
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from rundirs import assert_same_run, digests, frames, rows, series, tiny_scene_file, wait_for, warpfib

from warpfib.cli import main
from warpfib.io.checkpoint import read_checkpoint
from warpfib.io.hdf5 import SERIES_UNITS, SeriesError, SeriesFile, export
from warpfib.run import resume, run
from warpfib.scene import Scene
from warpfib.scene.overrides import assign

SCENES = Path(__file__).resolve().parents[1] / "scenes"
SCENE = SCENES / "ci_settling.toml"


def short_scene(steps, interval=50, extra=""):
    text = (
        SCENE.read_text().replace("interval = 100", f"interval = {interval}").replace("steps = 300", f"steps = {steps}")
    )
    return Scene.from_text(text + extra, name="short")


def test_resume_drops_what_the_stopped_leg_wrote_after_its_checkpoint(tmp_path):
    out = tmp_path / "run"
    run(short_scene(200), "cpu", out, steps=100, progress=False)
    at_100 = (out / "checkpoint.h5").read_bytes()
    resume(out, "cpu", steps=200, progress=False)  # frames and series to step 200
    (out / "checkpoint.h5").write_bytes(at_100)  # as if killed after step 200 with the checkpoint at 100
    resume(out, "cpu", steps=150, progress=False)
    assert list(frames(out)) == [0.0, 50.0, 100.0, 150.0]
    assert list(series(out)["step"]) == [0, 50, 100, 150]


def test_checkpoint_resume_is_bit_identical(device, tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    run(short_scene(200), device, straight, progress=False)
    run(short_scene(200), device, split, steps=100, progress=False)
    resume(split, device, steps=200, progress=False)
    assert read_checkpoint(split / "checkpoint.h5").step == 200
    assert_same_run(straight, split)


def test_plain_resume_reaches_the_target_the_run_was_started_with(tmp_path, capsys):
    """run --steps 600 (the scene says 300), stopped by Ctrl-C: plain `resume` goes on to 600;
    an explicit --steps replaces the target; at the target, resume changes nothing."""
    scene = tiny_scene_file(tmp_path, steps=300)
    out = tmp_path / "run"
    proc = warpfib("run", scene, "--out", out, "--steps", 600, "--device", "cpu", "--quiet")
    wait_for(lambda: rows(out) >= 10, what="10 rows")
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert f"continue with: warpfib resume {out}" in stdout
    stopped = read_checkpoint(out / "checkpoint.h5")
    assert 45 <= stopped.step < 600 and stopped.target == 600
    assert main(["resume", str(out), "--quiet"]) == 0
    assert read_checkpoint(out / "checkpoint.h5").step == 600
    assert main(["resume", str(out), "--steps", "700", "--quiet"]) == 0
    assert read_checkpoint(out / "checkpoint.h5").step == 700
    before = digests(out)
    capsys.readouterr()
    assert main(["resume", str(out), "--quiet"]) == 0
    assert "at its target, step 700" in capsys.readouterr().out
    assert digests(out) == before


UNITS = "\n[units]\nviscosity = 1.0e-6\ndensity = 998.0\ndiameter = 1.19e-4\n"


def test_every_series_dataset_has_its_units(tmp_path):
    lattice, si = tmp_path / "lattice", tmp_path / "si"
    run(short_scene(50), "cpu", lattice, progress=False)
    scene = short_scene(50, extra=UNITS)
    run(scene, "cpu", si, progress=False)
    with h5py.File(lattice / "series.h5") as f:
        for name, data in f["series"].items():
            assert data.attrs["units"] == SERIES_UNITS[name][0], name
            assert "si_factor" not in data.attrs
    with h5py.File(si / "series.h5") as f:
        data = f["series"]
        assert set(data) >= {"step", "time", "position", "velocity", "omega", "settling_reynolds"}
        assert all("units" in d.attrs for d in data.values())
        assert data["position"].attrs["si_units"] == "m"
        assert data["position"].attrs["si_factor"] == scene.units.dx
        assert data["velocity"].attrs["si_factor"] == scene.units.dx / scene.units.dt
        assert data["time"].attrs["si_factor"] == scene.units.dt
        assert "si_factor" not in data["settling_reynolds"].attrs


@pytest.mark.parametrize(
    "name, assignments",
    [
        ("ci_settling", ["particles.rigid=false", "groups.sigma=5"]),
        ("ci_settling", ["particles.rigid=false", "groups.sigma=5", 'particles.bending="linear"']),
        ("ci_microchannel", []),
        ("ci_tank", ["particles.rigid=false", "groups.sigma=50", "impeller.clearance=13"]),
        ("ci_tank_single", []),
    ],
    ids=["rod", "linear-beam", "clamped-flow", "tank", "tank-single"],
)
def test_every_series_of_every_kind_of_scene_has_its_units(tmp_path, name, assignments):
    """Each model's series (bending, clamp and flow control, impeller and contacts) through `run`."""
    text = (SCENES / f"{name}.toml").read_text()
    for assignment in [*assignments, "output.interval=2", "output.checkpoint=0"]:
        text = assign(text, assignment)
    run(Scene.from_text(text, name=name), "cpu", tmp_path / "run", steps=4, progress=False)
    with h5py.File(tmp_path / "run" / "series.h5") as f:
        assert len(f["series"]["step"]) == 3
        for data_name, data in f["series"].items():
            assert data.attrs["units"] == SERIES_UNITS[data_name][0], data_name


def test_a_run_being_written_opens_in_h5py_and_plots(tmp_path):
    """A plain h5py.File (file locking on) and `warpfib plot` on a run in progress; then
    SIGTERM stops it like Ctrl-C."""
    out = tmp_path / "run"
    proc = warpfib("run", tiny_scene_file(tmp_path), "--out", out, "--device", "cpu", "--quiet")
    wait_for(lambda: rows(out) >= 3, what="3 rows")
    with h5py.File(out / "series.h5", "r") as f:
        steps, position = f["series/step"][:], f["series/position"][:]
    assert proc.poll() is None, "the run ended before it was read"
    assert len(steps) >= 3 and len(position) == len(steps)
    np.testing.assert_array_equal(steps, 5 * np.arange(len(steps)))
    assert main(["plot", str(out)]) == 0
    assert (out / "plots" / "height.png").read_bytes()[:4] == b"\x89PNG"
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr


def test_every_dataset_of_a_live_series_reads_whole_while_the_run_writes(tmp_path):
    """A reader in this process reads every dataset whole, in each way h5py offers (ds[()],
    np.asarray, read_direct), as fast as it can while a run in another process adds a row every
    5 steps and grows its block: every read succeeds and agrees with the rows of its index, and
    from the moment series.h5 exists every read finds the same datasets."""
    out = tmp_path / "run"
    proc = warpfib("run", tiny_scene_file(tmp_path), "--out", out, "--device", "cpu", "--quiet")
    wait_for(lambda: (out / "series.h5").is_file(), what="series.h5")
    reads, seen, names, start = 0, set(), [], time.monotonic()
    try:
        while (len(seen) < 30 or time.monotonic() - start < 3.0) and time.monotonic() - start < 120:
            with h5py.File(out / "series.h5", "r") as f:  # reopened for each read: the file is replaced whole
                names.append(sorted(f["series"]))
                for name, data in f["series"].items():
                    whole, direct = data[()], np.empty(data.shape, data.dtype)
                    data.read_direct(direct)
                    np.testing.assert_array_equal(np.asarray(data), whole, err_msg=name)
                    np.testing.assert_array_equal(direct, whole, err_msg=name)
                    reads += 3
                    if name == "step":  # no fill value (-1): every row the index maps is in its block
                        np.testing.assert_array_equal(whole, 5 * np.arange(len(whole)))
                        seen.add(len(whole))
        assert proc.poll() is None, "the run ended while it was read"
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=120)
    print(
        f"\n{reads} whole-dataset reads over {len(seen)} index versions ({min(seen)} to {max(seen)} rows), none failed"
    )
    assert len(seen) >= 30
    assert {"step", "position", "velocity"} <= set(names[-1]), names[-1]
    assert all(found == names[-1] for found in names), f"{len(names)} reads; the first found {names[0]}"


def test_a_series_without_its_block_files_is_refused_by_name(tmp_path, capsys):
    """series.h5 copied without series.d/: its `files` attribute names what must sit beside it,
    and `warpfib plot` and `export` refuse in one line naming the missing block, writing nothing."""
    out = tmp_path / "run"
    run(short_scene(100), "cpu", out, progress=False)
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(out / "series.h5", alone / "series.h5")
    with h5py.File(alone / "series.h5", "r") as f:
        assert json.loads(f.attrs["files"]) == ["series.d/000000.h5"]
    capsys.readouterr()
    assert main(["plot", str(alone)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "missing: series.d/000000.h5" in err[0], err
    assert sorted(p.name for p in alone.iterdir()) == ["series.h5"]  # no plots/ with empty figures
    with pytest.raises(SeriesError, match="series.d/000000.h5"):
        export(alone / "series.h5", tmp_path / "one.h5")
    assert main(["plot", str(out)]) == 0  # the control: the same series with its blocks


def test_series_blocks_are_compressed_and_export_to_one_equal_file(tmp_path):
    """Rows of 411 particles (a tank's) in gzip-compressed single-chunk blocks, smaller than the
    raw numbers; `export` writes the same numbers and units into one file without blocks."""
    rng = np.random.default_rng(0)

    def row(step):
        return {
            "step": step * 267,
            "position": rng.uniform(0, 160, (411, 3)).astype(np.float32),
            "delta_w_magnitude": np.zeros(411),
        }

    series = SeriesFile(tmp_path / "series.h5", "scene text", {"viscosity": 0.1}, row(0))
    for step in range(50):
        series.append(row(step))
    block = tmp_path / "series.d" / "000000.h5"
    with h5py.File(block) as f:
        assert f["position"].compression == "gzip" and f["position"].chunks == (50, 411, 3)
    assert block.stat().st_size < 0.8 * 50 * 411 * (12 + 8)  # zeros and shuffled float32 compress
    export(tmp_path / "series.h5", tmp_path / "one.h5")
    (tmp_path / "series.h5").rename(tmp_path / "moved.h5")  # the export needs no blocks beside it
    with h5py.File(tmp_path / "one.h5") as f, h5py.File(tmp_path / "moved.h5") as g:
        assert "blocks" not in f.attrs and f.attrs["scene"] == "scene text"
        for name in ("step", "position", "delta_w_magnitude"):
            assert (
                np.array_equal(f["series"][name][:], series_rows(tmp_path, name))
                and f["series"][name].compression == "gzip"
            )
            assert f["series"][name].attrs["units"] == g["series"][name].attrs["units"]


def series_rows(folder, name):
    with h5py.File(folder / "series.d" / "000000.h5") as f:
        return f[name][:]


def test_plot_writes_pngs(tmp_path):
    out = tmp_path / "run"
    run(short_scene(100), "cpu", out, progress=False)
    assert main(["plot", str(out)]) == 0
    for name in ("settling_reynolds.png", "height.png"):
        assert (out / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_refuses_a_folder_without_a_series_in_one_line(tmp_path, capsys):
    assert main(["plot", str(tmp_path / "missing")]) == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["plot", str(empty)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all("no series.h5" in line for line in err)
    assert list(empty.iterdir()) == []  # no empty plots/ left behind


def test_run_refuses_an_occupied_directory_unless_told_to_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["run", str(SCENE), "--out", str(out), "--steps", "20", "--device", "cpu", "--quiet"]
    assert main(args) == 0
    (out / "notes.txt").write_text("mine")
    before = digests(out)
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "--overwrite" in err[0] and str(out) in err[0]
    assert digests(out) == before
    assert main([*args, "--steps", "10", "--overwrite"]) == 0
    assert read_checkpoint(out / "checkpoint.h5").step == 10
    assert (out / "notes.txt").read_text() == "mine"


def test_an_unavailable_device_is_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(SCENE), "--out", str(out), "--device", "cuda:7", "--quiet"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "cuda:7" in err[0] and "not allowed" in err[0]
    assert not out.exists()


RESULT_LINES = (
    r"step 300: settling Reynolds number, measured [0-9.e-]+",
    r"speed: [0-9.e+]+ steps/s, [0-9.e+]+ MLUPS on \S+ \(after the first step\)",
    r"wrote \S+",
)


def test_quiet_run_of_the_default_scene_prints_only_its_result_lines(tmp_path):
    """No Warp banner, no module-load lines, no CUDA-driver notice: stdout and stderr together."""
    cmd = [sys.executable, "-m", "warpfib.cli", "run", str(SCENE), "--out", str(tmp_path / "run"), "--quiet"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    lines = done.stdout.splitlines()
    assert len(lines) == len(RESULT_LINES)
    for line, pattern in zip(lines, RESULT_LINES):
        assert re.fullmatch(pattern, line), line


def test_a_run_directory_has_one_writer_at_a_time(tmp_path, capsys):
    """resume beside a live run, and run --overwrite over it, are refused in one line naming
    the run's pid, and the live run goes on undisturbed; once it is gone its lock is free."""
    scene = tiny_scene_file(tmp_path)
    out = tmp_path / "run"
    proc = warpfib("run", scene, "--out", out, "--device", "cpu", "--quiet")
    try:
        wait_for(lambda: rows(out) >= 3, what="3 rows")
        capsys.readouterr()
        assert main(["resume", str(out), "--quiet"]) == 2
        assert main(["run", str(scene), "--out", str(out), "--overwrite", "--device", "cpu", "--quiet"]) == 2
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 2 and all(f"in use by another warpfib process (pid {proc.pid}" in line for line in err), err
        seen = rows(out)
        wait_for(lambda: rows(out) > seen, what="a row after the refusals")
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, stderr
    steps = series(out)["step"]
    np.testing.assert_array_equal(steps, 5 * np.arange(len(steps)))
    assert main(["resume", str(out), "--steps", str(read_checkpoint(out / "checkpoint.h5").step + 5), "--quiet"]) == 0


def _catches(pid: int, number: int) -> bool:
    """Process `pid` has a handler for signal `number` (its SigCgt mask in /proc)."""
    with open(f"/proc/{pid}/status") as status:
        mask = next(line for line in status if line.startswith("SigCgt:")).split()[1]
    return bool(int(mask, 16) >> (number - 1) & 1)


@pytest.mark.parametrize("number", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_while_warpfib_starts_exits_130_in_one_line(number, tmp_path):
    """Ctrl-C or SIGTERM from the instant the command takes the signals (its first line, before
    it imports Warp, most of its start-up: `python3 -X importtime -m warpfib.cli --help`): exit
    130 with one line, no traceback, nothing written. Struck on a clock from the process start
    instead, a loaded machine can still be in Python's own start-up, before any line of warpfib."""
    for delay in (0.0, 0.05, 0.1):
        out = tmp_path / f"run-{delay}"
        proc = warpfib("run", SCENE, "--out", out, "--device", "cpu", "--quiet")
        wait_for(
            lambda proc=proc: proc.poll() is not None or _catches(proc.pid, signal.SIGTERM),
            what="warpfib to take SIGTERM",
        )
        time.sleep(delay)
        proc.send_signal(number)
        _, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 130, (delay, stderr)
        lines = stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("warpfib: ") and "Traceback" not in stderr, (delay, stderr)
        assert not out.exists(), f"struck {delay} s after it took the signals, it went on to set up {out}"


@pytest.mark.parametrize("step, rows, last_output", [(10, 3, 20), (10, 0, 5), (10, 2, -1)])
def test_a_checkpoint_forged_with_a_valid_checksum_but_impossible_outputs_is_refused(tmp_path, step, rows, last_output):
    """A checkpoint written whole (its checksums valid) whose step comes before its last output,
    or whose row count and last output disagree, is refused by name; a consistent one reads."""
    from warpfib.io.checkpoint import Checkpoint, CheckpointError, read_checkpoint, write_checkpoint

    def written(name, **counts):
        path = tmp_path / name
        write_checkpoint(
            path,
            Checkpoint(
                scene="",
                step=step,
                target=100,
                device="cpu",
                outputs=("series.h5",),
                state={"x": np.zeros(3)},
                **counts,
            ),
        )
        return path

    assert read_checkpoint(written("good.h5", rows=3, last_output=step)).step == step
    with pytest.raises(CheckpointError, match="forged.h5 is inconsistent"):
        read_checkpoint(written("forged.h5", rows=rows, last_output=last_output))


def test_a_checkpoint_without_output_digests_is_refused_by_name(tmp_path):
    """A checkpoint that follows written rows but records no digests of them (as written before
    the digests were) is refused with a line that says so, and nothing in the directory changes."""
    from warpfib.io.checkpoint import write_checkpoint
    from warpfib.run import RunError

    out = tmp_path / "run"
    run(short_scene(200), "cpu", out, steps=100, progress=False)
    checkpoint = read_checkpoint(out / "checkpoint.h5")
    assert checkpoint.rows > 0 and checkpoint.digests
    write_checkpoint(out / "checkpoint.h5", dataclasses.replace(checkpoint, digests={}))
    before = digests(out)
    with pytest.raises(RunError, match="records no digests"):
        resume(out, "cpu", steps=200, progress=False)
    assert digests(out) == before
