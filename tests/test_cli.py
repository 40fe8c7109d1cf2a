"""The command line as a new user meets it: --version, the licence, usage and defaults in every
--help, devices that are not here, check refusing what run refuses, the progress bar's rate and
ETA, and a tank run's result lines."""

import argparse
import contextlib
import io
import re
import tomllib
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest
import warp as wp

from warpfib.cli import _parser, main
from warpfib.run import _Progress
from warpfib.tank import TankRun, mean_height

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
TANK = SCENES / "ci_tank.toml"
CLEAR = ["--set", "impeller.clearance=13"]  # ci_tank's impeller raised clear of its random start


def test_version_is_the_installed_package_version(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert done.value.code == 0 and capsys.readouterr().out == f"warpfib {version}\n"


def test_licence_is_mit_and_named_in_the_package():
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "warpfib developers" in text
    assert tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["license"] == {"file": "LICENSE"}


@pytest.mark.parametrize(
    "command",
    [["demo"], ["check", "s.toml"], ["run", "s.toml"], ["bed", "s.toml", "--out", "b"], ["resume", "r"], ["plot", "r"]],
)
def test_an_unknown_option_shows_the_subcommands_usage(command, capsys):
    with pytest.raises(SystemExit) as done:
        main([*command, "--no-such-option"])
    err = capsys.readouterr().err
    assert done.value.code == 2
    assert err.startswith(f"usage: warpfib {command[0]} ") and "unrecognized arguments: --no-such-option" in err, err


def test_every_option_shows_its_default_in_help():
    """Every option's help ends with its default in brackets; where the default is a value,
    that value, as the parser holds it."""
    _, commands = _parser()
    for name, parser in commands.items():
        text = "".join(parser.format_help().split())  # without the wrapping (which may break at a hyphen)
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction) or not action.option_strings:
                continue
            shown = "".join((action.help % {"default": action.default}).split())
            assert shown in text and shown.endswith("]"), (name, action.dest, shown)
            if action.default not in (None, False):
                assert shown.endswith(f"[{action.default}]"), (name, action.dest, shown)


def test_plot_takes_the_steady_window_of_the_tank_analysis():
    _, commands = _parser()
    args = commands["plot"].parse_args(["runs/x", "--start", "100", "--window", "5"])
    assert (args.start, args.window) == (100.0, 5.0)
    assert commands["plot"].parse_args(["runs/x"]).window == 25.0


ABSENT = ["cuda:99"] + ([] if wp.is_cuda_available() else ["cuda"])  # "cuda" is here on a machine with a GPU


@pytest.mark.parametrize("absent", ABSENT)
@pytest.mark.parametrize(
    "command",
    [
        ["demo"],
        ["check", str(TANK), *CLEAR],
        ["run", str(TANK), "--out", "r", *CLEAR],
        ["bed", str(TANK), "--out", "b"],
        ["resume", "r"],
    ],
)
def test_a_device_that_is_not_here_is_one_line_and_exit_2(command, absent, capfd, tmp_path, monkeypatch):
    """Not a traceback, and not Warp's CUDA error lines (printed by its native library, so
    captured at the file descriptors) before it; the directory of a resume is left alone."""
    monkeypatch.chdir(tmp_path)
    if command[0] == "resume":
        settling = str(SCENES / "ci_settling.toml")
        here = "cpu" if wp.is_cpu_available() else "cuda:0"  # a GPU machine's Warp may have no CPU device
        assert main(["run", settling, "--steps", "1", "--out", "r", "--quiet", "--device", here]) == 0
        capfd.readouterr()
    assert main([*command, "--device", absent]) == 2
    out, err = capfd.readouterr()
    assert "Warp CUDA error" not in out + err and "Traceback" not in out + err
    assert err.count("\n") == 1 and err.startswith("warpfib: ") and f'--device = "{absent}" is not allowed' in err, err
    assert not (tmp_path / "b").exists()


def test_check_refuses_what_run_refuses_in_the_same_line(capsys, tmp_path, monkeypatch):
    """ci_tank's random start puts particle 2 into the impeller: check says so as run does, in
    one line, exit 2, nothing written; raised clear of it, both go ahead."""
    monkeypatch.chdir(tmp_path)
    lines = []
    for command in (["check", str(TANK)], ["run", str(TANK), "--quiet", "--out", "r"]):
        assert main(command) == 2
        out, err = capsys.readouterr()
        assert out == "" and err.count("\n") == 1 and "particle 2 (centre" in err and "overlaps the impeller" in err
        lines.append(err)
    assert lines[0] == lines[1] and not (tmp_path / "r").exists()
    assert main(["check", str(TANK), *CLEAR]) == 0
    assert "no warnings" in capsys.readouterr().out


def test_check_names_the_stokes_bound_apart_from_the_measured_number(capsys):
    assert main(["check", str(SCENES / "ci_settling.toml"), "--device", "cpu"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^  stokes_settling_reynolds +[0-9.]+$", out, flags=re.M) and "  settling_reynolds" not in out


def _progress(target=1000, cells=1000):
    fluid = SimpleNamespace(block=SimpleNamespace(cells=cells))
    scene = SimpleNamespace(units=None, domain=SimpleNamespace(shape=(16, 16, 40)))
    sim = SimpleNamespace(steps=0, scene=scene, fluid=fluid, device="cpu")
    return sim, _Progress(sim, target, enabled=False)


def test_rate_eta_and_speed_leave_out_the_compiling_first_step():
    """A first step of 60 s (compilation), then 200 steps at 100 a second: the bar shows 100
    step/s and 8 s to go for the 799 steps left, and the final speed line says the same."""
    sim, bar = _progress()
    sim.steps = 1
    bar.advanced(1, 60.0)
    assert bar.postfix(sim.steps).startswith("ETA …")  # nothing measured yet
    for _ in range(2):
        sim.steps += 100
        bar.advanced(100, 1.0)
    assert bar.rate() == pytest.approx(100.0)
    assert bar.postfix(sim.steps) == "ETA 00:07, 100 step/s, 0.1 MLUPS"  # 799 steps / 100 a second, 1000 cells
    assert bar.speed() == "speed: 100 steps/s, 0.1 MLUPS on cpu (after the first step)"


def test_a_tank_bar_shows_the_power_number_and_height_of_the_last_row_written():
    """From the row the run has just written, not from the device (this run has none): Po
    (total) and <z_p>/H of centres at z = 4 and 8 in a tank 40 cells tall, 0.15; row 0's Po
    is NaN (no step turned the impeller), shown as "…"."""
    sim, bar = _progress()
    assert bar.postfix(sim.steps) == "ETA …, … step/s, … MLUPS"
    row = {"power_number": np.float64(np.nan), "position": np.array([[8.0, 8.0, 4.0], [8.0, 8.0, 8.0]], np.float32)}
    bar.observed(row)
    assert bar.postfix(sim.steps) == "ETA …, … step/s, … MLUPS, Po …, <z_p>/H 0.15"
    bar.observed(row | {"power_number": np.float64(4.2349)})
    assert bar.postfix(sim.steps).endswith(", Po 4.23, <z_p>/H 0.15")
    bar.observed({"step": np.int64(10)})  # not a tank's row: nothing changes
    assert bar.postfix(sim.steps).endswith(", Po 4.23, <z_p>/H 0.15")


@pytest.fixture(scope="module")
def tank_runs(tmp_path_factory) -> tuple:
    """Two identical 20-step runs of ci_tank (impeller clear of the start, outputs every 10):
    their directories, what the first printed and its progress bar (the second is quiet)."""
    folder = tmp_path_factory.mktemp("tank")
    printed, bars = [], []
    for name, quiet in (("a", []), ("b", ["--quiet"])):
        with pytest.MonkeyPatch.context() as patch:
            patch.chdir(folder)
            text, bar = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(text), contextlib.redirect_stderr(bar):
                status = main(
                    [
                        "run",
                        str(TANK),
                        "--steps",
                        "20",
                        "--set",
                        "output.interval=10",
                        *CLEAR,
                        *quiet,
                        "--device",
                        "cpu",
                        "--out",
                        name,
                    ]
                )
            assert status == 0
            printed.append(text.getvalue())
            bars.append(bar.getvalue())
    return folder / "a", folder / "b", printed[0], bars[0]


def test_a_tank_run_bar_ends_on_its_last_row(tank_runs):
    """The bar's last line shows the Po (total) and <z_p>/H of the series' last row, as the
    result lines do."""
    a, _, _, bar = tank_runs
    tank = TankRun.load(a)
    last = bar.replace("\r", "\n").strip().splitlines()[-1]
    assert f"Po {tank.power_number['total'][-1]:.3g}, <z_p>/H {mean_height(tank)[-1]:.3g}]" in last, bar
    assert "20/20" in last


def test_tank_run_prints_its_power_numbers_and_mean_height(tank_runs):
    """Po fluid, solids and total of the last interval and <z_p>/H: the series' last row, and
    no settling Reynolds number (the bodies are stirred, not settling)."""
    a, _, printed, _ = tank_runs
    tank = TankRun.load(a)
    po = {name: values[-1] for name, values in tank.power_number.items()}
    assert np.isfinite(list(po.values())).all()
    assert po["total"] == pytest.approx(po["fluid"] + po["solids"], rel=1e-6)
    assert (
        f"step 20: power number Po over the last output interval: fluid {po['fluid']:.4g}, solids "
        f"{po['solids']:.4g}, total {po['total']:.4g}" in printed
    )
    height = mean_height(tank)[-1]
    assert 0.0 < height < 1.0 and f"step 20: mean centre height <z_p>/H {height:.4g}" in printed
    assert "Reynolds" not in printed


def test_row_0_of_torque_and_power_is_nan_and_identical_runs_compare_equal(tank_runs):
    """Row 0 is the start: no step has turned the impeller, so its interval means are NaN (no
    torque measured), and the README says so; later rows are finite. Two identical runs hold
    the same series, compared with NaN equal to NaN."""
    a, b, _, _ = tank_runs
    names = ("torque_fluid", "torque_solids", "power_number_fluid", "power_number_solids", "power_number")
    with h5py.File(a / "series.h5", "r") as fa, h5py.File(b / "series.h5", "r") as fb:
        for name in names:
            values = fa["series"][name][:]
            assert np.isnan(values[0]) and np.isfinite(values[1:]).all(), name
        for name in fa["series"]:
            assert np.array_equal(fa["series"][name][:], fb["series"][name][:], equal_nan=True), name
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert "row 0 (step 0) holds NaN" in readme and "equal_nan=True" in readme
