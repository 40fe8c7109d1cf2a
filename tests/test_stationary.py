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
    # ten blocks of 15 revolutions: successive means differ by 0.045, a scatter of 0.045 / sqrt(2)
    assert slope == pytest.approx(0.003, rel=1e-9)
    assert error == pytest.approx(0.045 / np.sqrt(2) / np.sqrt(15.0**2 * 82.5), rel=1e-3)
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
