"""The measured stability map enforced: `check` refuses what the map shows diverging (and those
scenes do diverge), accepts and warns near the limits (and those scenes run), and the limits
read from a map follow its points."""

import sys
from pathlib import Path

import pytest

from warpfib import stability
from warpfib.cli import main
from warpfib.scene import Scene
from warpfib.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
sys.path.insert(0, str(ROOT / "tools"))
from stability_map import Point  # noqa: E402  (the map's own boxes)

BASE = (SCENES / "ci_settling.toml").read_text()  # a d = 6 cylinder, gamma = 1.25, tau = 0.75, Ar = 4.15
STEPS = 500  # every refused scene's map point diverged well before this; a short run of the accepted ones


def scene_text(tau=0.75, ar=4.15, gamma=1.25) -> str:
    text = BASE.replace("tau = 0.75 ", f"tau = {tau} ").replace("Ar = 4.15 ", f"Ar = {ar} ")
    return text.replace("gamma = 1.25", f"gamma = {gamma}").replace('dir = "output/ci_settling"', 'dir = "out"')


# name: (scene, the refusal's first words: the knob at fault)
REFUSED = {
    "tau below the window": (scene_text(tau=0.55), "fluid.tau = 0.55 is not allowed for free cylinders"),
    "tau above the window": (scene_text(tau=1.5), "fluid.tau = 1.5 is not allowed for free cylinders"),
    "settling too fast": (scene_text(ar=3000.0), "the settling speed estimate"),
}
# name: (scene, a warning check must print, or None)
ACCEPTED = {
    "the paper's tau": (scene_text(), None),
    "a heavy cylinder at low tau": (scene_text(tau=0.51, gamma=10.0), None),
    "tau near the upper limit": (scene_text(tau=1.0), "fluid.tau = 1 is near the stability map's upper limit of tau"),
}


def check(text, directory, monkeypatch, capsys) -> tuple:
    """(exit status, stdout, stderr) of `warpfib check` on the scene text, run in `directory`."""
    monkeypatch.chdir(directory)
    (directory / "scene.toml").write_text(text)
    status = main(["check", "scene.toml", "--device", "cpu"])
    return (status, *capsys.readouterr())


@pytest.mark.parametrize("name", REFUSED)
@pytest.mark.filterwarnings("ignore:.*did not converge the mid-step angular velocity")  # on the way to diverging
def test_check_refuses_what_the_map_shows_diverging_and_it_diverges(name, tmp_path, monkeypatch, capsys):
    text, fragment = REFUSED[name]
    status, _, err = check(text, tmp_path, monkeypatch, capsys)
    assert status == 2
    assert err.startswith(f"warpfib: scene.toml: {fragment}") and err.count("\n") == 1, err
    assert "tools/stability_map.py" in err and ("raise" in err or "lower" in err or "smaller" in err), err
    sim = Simulation(Scene.from_text(text), "cpu")
    with pytest.raises(FloatingPointError):
        while sim.steps < STEPS:
            sim.advance(10)
            sim.check_diverged()


@pytest.mark.parametrize("name", ACCEPTED)
def test_check_accepts_what_the_map_shows_stable_and_it_runs(name, tmp_path, monkeypatch, capsys):
    text, warning = ACCEPTED[name]
    status, out, _ = check(text, tmp_path, monkeypatch, capsys)
    assert status == 0
    map_warnings = [line for line in out.splitlines() if "stability map" in line]
    if warning is None:
        assert not map_warnings, out
    else:
        assert any(line.startswith(f"warning: {warning}") for line in map_warnings), out
    assert main(["run", "scene.toml", "--device", "cpu", "--steps", str(STEPS), "--quiet"]) == 0


def test_larger_spheres_stand_lower_tau():
    """The tau window widens with d (the map's sphere series): a settling sphere at tau = 0.54 is
    refused at d = 8 and passes at d = 12, where the map measured it stable."""
    findings = {d: stability.assess(Point(shape="sphere", d=d, tau=0.54).scene()) for d in (8, 12)}
    assert [f.diverges for f in findings[8]] == [True] and findings[8][0].message.startswith(
        "fluid.tau = 0.54 is not allowed"
    )
    assert findings[12] == []


def point(outcome, **knobs) -> dict:
    base = {
        "shape": "cylinder",
        "d": 6,
        "tau": 0.75,
        "ar": 4.15,
        "gamma": 1.25,
        "sigma": None,
        "pitch": None,
        "storage": "fp32",
        "collision": "trt",
    }
    return base | knobs | {"outcome": outcome}


def test_tau_window_interpolates_between_measured_gammas_and_scales_with_d():
    points = [
        point("diverged", tau=0.55),
        point("stable", tau=0.6),
        point("stable", tau=1.0),
        point("diverged", tau=1.5),
    ]
    points += [
        point("diverged", tau=0.51, gamma=10.0),
        point("stable", tau=0.52, gamma=10.0),
        point("stable", tau=3.0, gamma=10.0),
    ]
    points += [point("diverged", tau=0.525, d=12), point("stable", tau=0.53, d=12), point("stable", tau=3.0, d=12)]
    low, high = stability.tau_window("cylinder", 1.25, 6, "fp32", "trt", points)
    assert (low.stable, low.diverged, 1.0 / high.stable, 1.0 / high.diverged) == pytest.approx((0.1, 0.05, 0.5, 1.0))
    low, high = stability.tau_window("cylinder", (1.25 * 10.0) ** 0.5, 6, "fp32", "trt", points)  # halfway in log gamma
    assert (low.stable, low.diverged) == pytest.approx((0.5 * (0.1 + 0.02), 0.5 * (0.05 + 0.01)))
    assert high.diverged == pytest.approx(0.5 * (1.0 + 0.0)) and low.inside
    low, _ = stability.tau_window("cylinder", 1.25, 12, "fp32", "trt", points)  # d = 12 halves the low edge
    assert (low.stable, low.diverged) == pytest.approx((0.03, 0.025))
    low, _ = stability.tau_window("cylinder", 1.25, 24, "fp32", "trt", points)
    assert not low.inside  # beyond the measured d: read at d = 12, warned, never refused
    points += [
        point("diverged", tau=0.52, collision="bgk"),
        point("stable", tau=0.55, collision="bgk"),
        point("stable", tau=3.0, collision="bgk"),
    ]
    low, high = stability.tau_window("cylinder", 1.25, 12, "fp32", "bgk", points)  # BGK's ratio to TRT at the base
    assert (low.stable, low.diverged) == pytest.approx((0.03 * 0.5, 0.025 * 0.4))
    assert high.diverged == 0.0  # BGK has no upper edge at the base: none anywhere


def test_sigma_and_solids_limits_are_the_last_stable_and_first_diverged_points():
    points = [
        point("diverged", sigma=0.1),
        point("diverged", sigma=0.2),
        point("stable", sigma=0.5),
        point("stable", sigma=5.0),
    ]
    edge = stability.sigma_limit(6, points)
    assert (edge.stable, edge.diverged, edge.inside) == pytest.approx((0.5, 0.2, True))
    dense = [
        point(outcome, pitch=p, solids_fraction=f)
        for outcome, p, f in (("stable", 15, 0.1), ("stable", 9, 0.28), ("diverged", 8, 0.35))
    ]
    edge = stability.solids_limit(dense)
    assert (1.0 / edge.stable, 1.0 / edge.diverged) == pytest.approx((0.28, 0.35))
