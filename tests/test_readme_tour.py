"""The README's five-minute tour run as written: the settling cylinder and the micro-channel
fiber (the tiny tank's block is run by test_tank_bed.py). Each line exits 0, the result lines
it prints are the last row of the series it wrote, and the run directory holds the plots and
the playback stage the tour opens."""

import re

import h5py
import numpy as np
import pytest
from readme import run_block

from warpfib.io.rundir import SERIES_FILE


def _last(run, name) -> float:
    """The size of a series' last row: the tour's scenes hold one particle, whose deflection
    has two lateral components."""
    with h5py.File(run / SERIES_FILE, "r") as f:
        return float(np.linalg.norm(f["series"][name][-1]))


def _printed(pattern, printed) -> float:
    return float(re.search(pattern, printed).group(1))


@pytest.mark.parametrize(
    "holding, words, result, series, plot",
    [
        (
            "warpfib run scenes/ci_settling.toml --out",
            ["check", "run", "plot"],
            r"settling Reynolds number, measured ([\d.e+-]+)",
            "settling_reynolds",
            "settling_reynolds.png",
        ),
        (
            "warpfib run scenes/ci_microchannel.toml --out",
            ["run", "plot"],
            r"tip deflection \|w\(l/2\)\|/l ([\d.e+-]+)",
            "tip_deflection",
            "height.png",
        ),
    ],
)
def test_readme_tour_block_runs_as_written(tmp_path, holding, words, result, series, plot):
    commands, results = run_block(tmp_path, holding)
    assert [c[1] for c in commands] == words and [c[0] for c in commands] == ["warpfib"] * len(words)
    assert [status for status, _ in results] == [0] * len(words), results
    run = tmp_path / commands[-1][2]
    printed = results[words.index("run")][1]
    value = _printed(result, printed)
    assert value > 0 and np.isclose(value, _last(run, series), rtol=1e-3), (value, printed)
    assert (run / "plots" / plot).is_file() and (run / "playback.usd").is_file()
