"""Steady-state detection and windowed averages (warpfib.stationary) on synthetic series with
known answers, and the tank's time axis tN and row cadence."""

import numpy as np
import pytest

from warpfib import stationary

T = np.arange(0.0, 150.0 + 1e-9, 0.1)  # tN, a row every 0.1 revolutions as the tank scenes write
WINDOW = 25.0


def ramp_then_plateau(seed, end=40.0, noise=0.005):
    """0.1 rising linearly to 0.36 at tN = end, flat after, plus white noise."""
    rng = np.random.default_rng(seed)
    return 0.1 + 0.26 * np.minimum(T / end, 1.0) + noise * rng.standard_normal(len(T))


def test_drift_of_a_noiseless_line_is_its_slope_far_outside_its_error():
    slope, error = stationary.drift(T, 2.0 + 0.003 * T)
    # ten blocks of 15 revolutions: successive means differ by 0.045, a scatter of 0.045 / (0.6745 sqrt(2))
    assert slope == pytest.approx(0.003, rel=1e-9)
    assert error == pytest.approx(0.045 / (0.6745 * np.sqrt(2)) / np.sqrt(15.0**2 * 82.5), rel=1e-3)
    assert not stationary.is_flat(T, 2.0 + 0.003 * T) and stationary.is_flat(T, np.full_like(T, 2.0))


@pytest.mark.parametrize("seed", range(5))
def test_the_steady_state_starts_where_the_ramp_ends(seed):
    """Ramp to tN = 40, then flat: the first window without drift starts within 0.2 windows (5
    revolutions) of 40, never before 35, and its mean is the plateau's to 4 standard errors."""
    y = ramp_then_plateau(seed)
    window = stationary.stationary_window(T, [y], WINDOW)
    assert window is not None
    assert 40.0 - 0.2 * WINDOW <= window.start <= 40.0 + 0.2 * WINDOW, window.start
    assert window.end == pytest.approx(window.start + WINDOW)
    rows = window.rows
    assert np.count_nonzero(rows) == pytest.approx(WINDOW / 0.1 + 1, abs=1)
    assert T[rows].min() == window.start and T[rows].max() <= window.end + 1e-9
    if window.start >= 40.0:
        assert y[rows].mean() == pytest.approx(0.36, abs=4 * 0.005 / np.sqrt(np.count_nonzero(rows)))


def test_a_window_of_too_few_rows_is_never_steady():
    """29 rows over a window: fewer than 3 a block, so no test, even of a constant."""
    t = np.linspace(0.0, 25.0, 29)
    assert stationary.drift(t, np.ones_like(t))[1] == np.inf and not stationary.is_flat(t, np.ones_like(t))
    assert stationary.stationary_window(t, [np.ones_like(t)], 25.0) is None
    t = np.linspace(0.0, 25.0, 30)
    assert stationary.stationary_window(t, [np.ones_like(t)], 25.0).start == 0.0


def test_a_single_jump_does_not_pass_for_scatter():
    """A series at rest (0) in its first row, then a slow fall of 0.004 over a window (40 times
    its noise): the jump must not inflate the scatter so much that the fall counts as no drift
    (the mean square of successive block differences would: it passes this as flat)."""
    t = np.arange(0.0, 30.0 + 1e-9, 0.1)
    y = np.where(t > 0, 1.0 - 0.004 * t / 25.0, 0.0) + 1e-4 * np.random.default_rng(0).standard_normal(len(t))
    assert not stationary.is_flat(t[t <= 25.0], y[t <= 25.0])


def test_every_series_must_be_steady():
    """The later of two series' plateaus decides: one flat from 40, one from 90."""
    window = stationary.stationary_window(T, [ramp_then_plateau(1), ramp_then_plateau(2, end=90.0)], WINDOW)
    assert window is not None and 85.0 <= window.start <= 95.0, window


def test_a_drifting_series_is_not_stationary():
    """A drift of 0.0005 a revolution (0.0125 over a window) under noise of 0.005: never steady."""
    rng = np.random.default_rng(0)
    y = 0.3 + 0.0005 * T + 0.005 * rng.standard_normal(len(T))
    assert stationary.stationary_window(T, [y], WINDOW) is None


def test_a_run_shorter_than_its_plateau_plus_a_window_is_not_stationary_yet():
    short = T <= 60.0  # flat from 40: 20 revolutions of plateau, less than a window
    assert stationary.stationary_window(T[short], [ramp_then_plateau(0)[short]], WINDOW) is None
    assert stationary.window_at(T[short], 40.0, WINDOW) is None
    window = stationary.window_at(T, 40.0, WINDOW)
    assert (window.start, window.end) == (40.0, 65.0) and "tN = 40 to 65 (251 rows)" == window.describe()


def synthetic_tank(folder, revolutions=150.0, plateau_from=100.0, sigma=50.0):
    """A tank series in the layout a run's export has (warpfib.io.hdf5.export): 20 particles
    whose mean height rises to 0.36 H at tN = plateau_from and stays, Δw/d steady at 0.2, Po fluid
    2 and solids 0.5 with noise; rows every 400 steps, N = 1/4000."""
    import json

    import h5py

    n, h, count = 1.0 / 4000, 240.0, 20
    derived = {
        "cells": [251, 251, 240],
        "revolutions_per_step": n,
        "impeller_diameter": 170.07,
        "ramp_steps": 4000,
        "diameter": 12.0,
        "length": 48.0,
        "sigma": sigma,
        "particle_volume": 5428.7,
    }
    rng = np.random.default_rng(3)
    step = np.arange(0, int(revolutions * 4000) + 1, 400)
    t, rows = step * n, len(step)
    z = h * (0.1 + 0.26 * np.minimum(t / plateau_from, 1.0))[:, None] + 2.0 * rng.standard_normal((rows, count))
    fluid, solids = 2.0 + 0.05 * rng.standard_normal(rows), 0.5 + 0.05 * rng.standard_normal(rows)
    position = np.stack([np.full((rows, count), 125.0), np.full((rows, count), 125.0), z], axis=-1)
    with h5py.File(folder / "series.h5", "w") as f:
        f.attrs["derived"] = json.dumps(derived)
        s = f.create_group("series")
        for name, values in {
            "step": step,
            "impeller_revolutions": t - 0.5,
            "position": position,
            "quaternion": np.tile([0.0, 0.0, 0.0, 1.0], (rows, count, 1)),
            "delta_w_magnitude": np.abs(0.2 + 0.01 * rng.standard_normal((rows, count))),
            "power_number_fluid": fluid,
            "power_number_solids": solids,
            "power_number": fluid + solids,
            "torque_steps": np.zeros((rows, 400, 2)),
        }.items():
            s.create_dataset(name, data=values)
    return folder


def test_tank_study_averages_the_25_revolutions_after_the_steady_state(tmp_path, capsys):
    """tools/tank_study.py on a synthetic run flat from tN = 100: the window starts within 5
    revolutions of 100 and spans 25, its means are the plateau's (<z_p>/H = 0.36, Po 2 + 0.5), and
    a run that stops at tN = 110 is "not stationary yet"."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    import tank_study

    steady, short = tmp_path / "steady", tmp_path / "short"
    steady.mkdir(), short.mkdir()
    synthetic_tank(steady), synthetic_tank(short, revolutions=110.0, sigma=5.0)
    rows = tank_study.main([str(steady), str(short), "--out", str(tmp_path / "figures")])
    out = capsys.readouterr().out
    start, end = rows[0]["window"]
    assert 95.0 <= start <= 105.0 and end == pytest.approx(start + 25.0), (start, end)
    assert rows[0]["<z_p>/H"] == pytest.approx(0.36, abs=0.01 if start < 100 else 0.002)
    assert rows[0]["Po_total"] == pytest.approx(2.5, abs=0.01) and rows[0]["<dw>/d"] == pytest.approx(0.2, abs=0.002)
    assert rows[1]["window"] is None and "not stationary yet" in out
    assert "<z_p> -> 0.36 H" in out and "total Po falls with sigma below 50" in out
    assert (tmp_path / "figures" / "tank_deflection.png").is_file()


def test_tank_grid_recovers_the_order_and_limit_of_a_power_law():
    """Po = 5 + 300 D^-1.5 at D = 113, 170, 227: order 1.5 and Po_inf = 5 to 1e-9; a sign change
    of the differences gives no order."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    import tank_grid

    points = [(d, 5.0 + 300.0 * d**-1.5) for d in (113.38, 170.07, 226.76)]
    result = tank_grid.richardson(points)
    assert result["order"] == pytest.approx(1.5, abs=1e-9) and result["limit"] == pytest.approx(5.0, abs=1e-9)
    assert tank_grid.richardson([(113.38, 5.2), (170.07, 5.1), (226.76, 5.15)])["order"] is None
    assert tank_grid.richardson(points[:2])["why"] == "2 stationary runs; the order needs 3"
