"""The README's Commands block run as written, with tiny step counts: each line exits 0. The
GPU run goes to cuda:0 where there is one, else to the CPU (two steps of the same scene)."""

import pytest
import warp as wp
from readme import ROOT, readme_block, run_in


def as_run_here(command: list, gpu: bool) -> list:
    """The command with tiny step counts (a run: 30 steps, 2 for the GPU scene on the CPU; a
    resume: twice the run's), and cuda:0 replaced by the CPU where there is no GPU."""
    command, steps = list(command), "30" if gpu else "2"
    if "--device" in command and not gpu:
        command[command.index("--device") + 1] = "cpu"
    if command[1] == "run" and "--steps" in command:
        command[command.index("--steps") + 1] = "30"
    elif command[1] == "run":
        command += ["--steps", steps]
    elif command[1] == "resume":
        command += ["--steps", str(2 * int(steps))]
    return command


def test_readme_commands_block_runs(tmp_path):
    gpu = wp.is_cuda_available()
    commands = readme_block("warpfib demo")
    assert [c[1] for c in commands] == ["check", "run", "run", "resume", "plot", "demo", "--version"]
    (tmp_path / "scenes").symlink_to(ROOT / "scenes")
    for command in commands[:-1]:
        status, printed = run_in(tmp_path, as_run_here(command, gpu))
        assert status == 0, (command, printed)
    assert any((tmp_path / "runs" / "settling" / "plots").iterdir())
    with pytest.raises(SystemExit) as version:
        run_in(tmp_path, commands[-1])
    assert version.value.code == 0
