"""Speed against accuracy: the [quality] presets, the tradeoff tool end to end on a two-point
sweep, the predictions `check` prints, and each preset's error on the tiny case inside the band
the measured table claims for it."""

import json
import math
import sys
from pathlib import Path

import pytest

from warpfib import prediction
from warpfib.cli import main
from warpfib.scene import Scene, SceneError
from warpfib.scene.quality import PRESETS

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import tradeoff  # noqa: E402

SETTLING = (ROOT / "scenes" / "settling.toml").read_text()
# settling.toml with the keys a preset sets left to it
OPEN = SETTLING.replace("iterations = 1\n", "").replace('storage = "fp32"\n', "").replace("segments = 20 ", "# ")


@pytest.mark.parametrize("name", PRESETS)
def test_preset_sets_the_knobs_left_open(name):
    scene = Scene.from_text(OPEN + f'\n[quality]\npreset = "{name}"\n')
    preset = PRESETS[name]
    assert scene.quality == name and scene.derived()["quality"] == name
    assert (scene.forcing.iterations, scene.fluid.storage) == (preset.iterations, preset.storage)
    assert scene.forcing.marker_spacing == 0.5  # given in settling.toml: the explicit key wins
    assert scene.particles.segments == min(round(preset.segments_per_diameter * 4), 48 // 2)  # l = 4d, 2-cell segments


def test_explicit_keys_win_over_the_preset_and_segments_stay_allowed():
    text = OPEN.replace("[forcing]", "[forcing]\niterations = 2").replace(
        "rigid = false", "rigid = false\nsegments = 7"
    )
    scene = Scene.from_text(text + '\n[quality]\npreset = "draft"\n')
    assert (scene.forcing.iterations, scene.particles.segments, scene.fluid.storage) == (2, 7, "fp16")
    short = OPEN.replace("diameter = 12 ", "diameter = 3 ").replace("size_d = [8, 8, 12]", "size = [24, 24, 36]")
    short = short.replace("position = [48.0, 48.0, 126.0]", "position = [12.0, 12.0, 30.0]")
    scene = Scene.from_text(short + '\n[quality]\npreset = "paper"\n')
    assert scene.particles.segments == 6  # 5 per d would be 2-cell segments of a 12-cell cylinder: l / 2 at most
    with pytest.raises(
        SceneError, match=r'quality.preset = "best" is not allowed: must be one of "draft", "standard", "paper"'
    ):
        Scene.from_text(OPEN + '\n[quality]\npreset = "best"\n')


def test_tradeoff_tool_runs_a_two_point_sweep_and_writes_its_record(tmp_path, monkeypatch, capsys):
    out = tmp_path / "sweep"
    argv = [
        "tradeoff.py",
        "--problems",
        "sphere",
        "--d",
        "4",
        "5",
        "--finest",
        "--presets",
        "standard",
        "--vary",
        "--device",
        "cpu",
        "--out",
        str(out),
        "--max-steps",
        "2000",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    tradeoff.main()
    record = json.loads((out / "tradeoff.json").read_text())
    assert [(r["problem"], r["d"], r["preset"]) for r in record["runs"]] == [
        ("sphere", 4, "standard"),
        ("sphere", 5, "standard"),
    ]
    for r in record["runs"]:
        assert r["converged"] and r["device"] == "CPU" and r["steps"] < 2000
        assert 0.0 < abs(r["error"]) < 0.15  # drag against Sangani & Acrivos, coarse spheres
        assert r["ms_per_step"] > 0.0 and r["wall_s"] == pytest.approx(1e-3 * r["ms_per_step"] * r["steps"], rel=1e-6)
        assert r["memory_estimate_bytes"] > 19 * 2 * 4 * r["cells"]
    assert (out / "tradeoff.png").stat().st_size > 0
    printed = capsys.readouterr().out
    assert "sphere d=4 standard" in printed and "wrote" in printed
    table = tmp_path / "table.json"
    monkeypatch.setattr(sys, "argv", ["tradeoff.py", "--merge", str(out / "tradeoff.json"), "--table", str(table)])
    tradeoff.main()
    tradeoff.main()  # merging the same runs again replaces them
    assert len(json.loads(table.read_text())["runs"]) == 2


def test_settling_reference_is_a_richardson_extrapolation_of_the_measured_order():
    runs = [
        {"box": "small", "d": d, "preset": "standard", "knobs": {}, "value": 0.3 - 0.6 / d**2, "dw": -0.1 + 0.2 / d}
        for d in (6, 8, 12)
    ]
    runs.append({"box": "small", "d": 8, "preset": "draft", "knobs": {}, "value": 0.2, "dw": -0.05})
    reference = tradeoff.Settling().references(runs)["small"]
    assert (reference["limit"]["value"], reference["limit"]["dw"]) == pytest.approx((0.3, -0.1))
    assert reference["order"]["value"] == pytest.approx(2.0) and reference["order"]["dw"] == pytest.approx(1.0)
    assert reference["from_d"] == [8, 12]
    assert runs[0]["error"] == pytest.approx(-0.6 / 36 / 0.3) and runs[3]["error"] == pytest.approx(0.2 / 0.3 - 1.0)
    assert runs[0]["dw_error"] == pytest.approx((0.2 / 6) / -0.1)
    # not converging monotonically: order 1 assumed, from the two finest
    assert tradeoff.order_from([(4, 1.0), (6, 1.2), (8, 1.1)]) is None
    runs[1]["value"] = 0.31
    reference = tradeoff.Settling().references(runs)["small"]
    assert reference["order"]["value"] == "1 (assumed)"
    assert reference["limit"]["value"] == pytest.approx(runs[2]["value"] + (runs[2]["value"] - 0.31) / (12 / 8 - 1))


def test_cost_model_fits_cells_and_markers_of_one_problem_and_never_extrapolates():
    runs = [
        {"device": "X", "cells": c, "markers": m, "ms_per_step": 2e-5 * c + 1e-3 * m}
        for c, m in ((1e4, 0), (1e5, 500), (3e4, 2000))
    ]
    runs = [r | {"problem": "sphere"} for r in runs] + [
        {"device": "X", "cells": 1e4, "markers": 0, "ms_per_step": 9.0, "problem": "tank"}
    ]
    (a, b), fitted = prediction.cost_model(runs, "X", "sphere", 5e4, 1000)
    assert (a, b, len(fitted)) == pytest.approx((2e-5, 1e-3, 3))
    with pytest.raises(LookupError, match="1 tank runs measured on X; a speed estimate needs 3"):
        prediction.cost_model(runs, "X", "tank", 1e4, 0)
    with pytest.raises(LookupError, match="nothing measured on Y"):
        prediction.cost_model(runs, "Y", "sphere", 5e4, 1000)
    # 1.25 x past the largest measured cells is still near; 1.3 x is not, nor markers past 2500
    prediction.cost_model(runs, "X", "sphere", 1.25e5, 0)
    with pytest.raises(LookupError, match=r"no measured sphere runs on X near 1.3e\+05 cells and 0 markers"):
        prediction.cost_model(runs, "X", "sphere", 1.3e5, 0)
    with pytest.raises(LookupError, match="near 5e\\+04 cells and 2.6e\\+03 markers"):
        prediction.cost_model(runs, "X", "sphere", 5e4, 2600)


def _settling_runs(ds, errors, tau=0.75):
    knobs = {"iterations": 1, "spacing": 0.5, "storage": "fp32"}
    return [
        {"problem": "settling", "quantity": "Re_s", "box": "small", "d": d, "tau": tau, "device": "X", "error": e}
        | knobs
        for d, e in zip(ds, errors)
    ]


def test_expected_error_interpolates_between_measured_diameters_only():
    scene = Scene.load(ROOT / "scenes" / "ci_settling.toml")  # d = 6, tau = 0.75
    band = prediction.expected_error(scene, _settling_runs([4, 9], [0.08, 0.02]))
    # a power law through (4, 8 %) and (9, 2 %) at d = 6
    assert band.value == pytest.approx(0.08 * (0.02 / 0.08) ** (math.log(6 / 4) / math.log(9 / 4)), rel=1e-12)
    assert (band.low, band.high, band.measured_d) == (0.02, 0.08, (4, 9))
    band = prediction.expected_error(scene, _settling_runs([5, 7], [0.05, 0.03]))  # d = 6 inside (5, 7)
    assert band.measured_d == (5, 7)
    for ds in ([8, 10], [2, 4]):  # 6 is more than 1.25 x outside both
        with pytest.raises(LookupError, match="no measured settling runs near d = 6 "):
            prediction.expected_error(scene, _settling_runs(ds, [0.05, 0.03]))
    with pytest.raises(LookupError, match="no measured settling runs near tau = 0.75"):
        prediction.expected_error(scene, _settling_runs([6], [0.05], tau=0.55))


def test_check_names_the_impeller_diameter_and_prints_no_number_outside_the_measured_tanks(capsys):
    """The tank runs measured so far are single-phase at D = 14.2 (d = 1) and 28 (no error, d = 2),
    on the CPU: the paper's single-phase tank (D = 170) and the tiny suspension tank (D = 10,
    with particle markers the measured tanks do not have; its impeller raised clear of the
    random start, which check refuses as run does) get no numbers."""
    for name, diameter, changes in (("tank_single", "170", []), ("ci_tank", "10", ["--set", "impeller.clearance=13"])):
        assert main(["check", str(ROOT / "scenes" / f"{name}.toml"), "--device", "cpu", *changes]) == 0
        out = capsys.readouterr().out
        assert f"expected error: no measured tank runs near D = {diameter} (measured at D = 14.2)" in out, out
        assert "expected run time: no measured tank runs on CPU near " in out and " 0 markers)" in out, out
        assert "expected run time ≈" not in out and "at d = " not in out, out


def test_check_prints_the_expected_error_and_run_time(capsys):
    assert main(["check", str(ROOT / "scenes" / "ci_settling.toml"), "--device", "cpu"]) == 0
    out = capsys.readouterr().out
    assert (
        "expected Re_s error ≈ " in out and " measured at d = 6; settling runs in the small box at tau = 0.75 " in out
    ), out
    assert (
        "expected run time ≈ " in out and " on CPU (300 steps at ≈ " in out and "measured settling runs there)" in out
    ), out


@pytest.mark.parametrize("name", PRESETS)
def test_preset_error_on_the_tiny_case_is_within_the_band_it_claims(name, tmp_path):
    """The tiny case is the fixed sphere at d = 6 (box 16^3); the table must hold its measured
    error for every preset, and a run now must land in the band `check` would print."""
    args = type("Args", (), {"max_steps": None, "device": "cpu"})
    scene = tradeoff.Sphere().scene(6, name, {}, args)
    band = prediction.expected_error(scene, [r for r in prediction.load_table() if r["device"] == "CPU"])
    assert band.device == "CPU" and band.measured_d == (6,)
    measured = tradeoff.Sphere().run(scene, args, tmp_path / "series.h5")
    assert measured["converged"]
    assert band.low * (1 - 0.02) <= abs(measured["error"]) <= band.high * (1 + 0.02), (measured["error"], band)
    assert math.isclose(abs(measured["error"]), band.value, rel_tol=0.02)
