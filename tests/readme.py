"""The README's command blocks, run as written: find a block by a line it holds, run its lines."""

import contextlib
import io
import re
import shlex
from pathlib import Path

import pytest

from warpfib.cli import main

ROOT = Path(__file__).resolve().parents[1]


def readme_block(holding: str) -> list:
    """The command lines (split as a shell would) of the README's code block holding `holding`."""
    blocks = re.findall(r"^```\n(.*?)^```", (ROOT / "README.md").read_text(), flags=re.M | re.S)
    holders = [b for b in blocks if holding in b]
    assert len(holders) == 1, f"the README has {len(holders)} code blocks holding {holding!r}, not one"
    block = holders[0]
    return [shlex.split(line, comments=True) for line in block.splitlines() if line.strip()]


def run_in(folder: Path, command: list) -> tuple:
    """(exit status, what it printed) of a `warpfib` command line run in `folder`."""
    printed = io.StringIO()
    with pytest.MonkeyPatch.context() as patch, contextlib.redirect_stdout(printed):
        patch.chdir(folder)
        status = main(command[1:])
    return status, printed.getvalue()


def run_block(folder: Path, holding: str) -> tuple:
    """The block holding `holding` run line by line in `folder`, which is given the scenes:
    (its command lines, their (exit status, what each printed))."""
    if not (folder / "scenes").exists():
        (folder / "scenes").symlink_to(ROOT / "scenes")
    commands = readme_block(holding)
    return commands, [run_in(folder, command) for command in commands]
