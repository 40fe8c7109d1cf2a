"""A job of several processes never hangs on one that is gone: a process killed mid-run ends the
job within 30 s with a message, and one whose run stops on an error takes the others down."""

import os
import re
import signal
import subprocess
import time
from pathlib import Path

from mpijobs import command, environment
from rundirs import TINY, rows, wait_for

ENDS_WITHIN = 30.0  # seconds


def _rank_process(rank: int, marker: str) -> int:
    """Pid of the warpfib process of `rank` whose command line holds `marker` (Linux /proc)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().split(b"\0")
            env = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"warpfib.cli" in cmdline and marker.encode() in b" ".join(cmdline) and f"PMI_RANK={rank}".encode() in env:
            return int(entry.name)
    raise AssertionError(f"no process of rank {rank} running {marker}")


def test_a_process_killed_mid_run_ends_the_job_with_a_message(tmp_path):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY)
    out = tmp_path / "killed"
    job = subprocess.Popen(
        command(2, "run", scene, "--out", out, "--device", "cpu", "--quiet"),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=environment(),
    )
    try:
        wait_for(lambda: rows(out) >= 3, timeout=120.0, what="the run to write its rows")
        os.kill(_rank_process(1, str(out)), signal.SIGKILL)
        killed = time.monotonic()
        output, _ = job.communicate(timeout=ENDS_WITHIN)
        assert time.monotonic() - killed < ENDS_WITHIN
    finally:
        job.kill()
    assert job.returncode != 0
    # mpiexec's report of the killed process, or the survivor's when MPI told it first
    assert re.search(r"signal 9|SIGNAL: 9|another process of the job has probably ended", output), output


def test_a_run_that_fails_on_one_process_takes_the_job_down(tmp_path):
    """The root fails before the run starts (an occupied run directory); the other process,
    already stepping, is ended by the root's abort instead of waiting for it."""
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY)
    out = tmp_path / "occupied"
    out.mkdir()
    (out / "notes.txt").write_text("not a run")
    start = time.monotonic()
    done = subprocess.run(
        command(2, "run", scene, "--out", out, "--device", "cpu", "--quiet"),
        capture_output=True,
        text=True,
        timeout=120.0,
        env=environment(),
    )
    assert time.monotonic() - start < 120.0
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"warpfib: {out} is not empty" in done.stderr
