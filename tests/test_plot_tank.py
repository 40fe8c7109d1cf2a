"""The tank figures as matplotlib objects (warpfib.plot.tank_figures), on made-up tank series:
a rigid run's deflection panel says why it is empty, runs whose curves coincide stay apart by
line style, and the log axis of the Δw pdf reaches well below its lowest bar."""

import math

import matplotlib
import numpy as np
import pytest

from warpfib.plot import RIGID_NOTE, tank_figures
from warpfib.tank import TankRun, deflection_pdf

matplotlib.use("Agg")

ROWS, INTERVAL = 21, 100  # outputs every 100 steps at 0.001 revolutions a step: tN 0 to 2


def made_up_run(name, sigma=None, seed=0) -> TankRun:
    """Four d = 4, l = 8 cylinders in a 16^3 tank; flexible (|Δw|/d per row) where sigma is given,
    mostly near 0.01 with one particle far out, so that the pdf has one low bar."""
    rng = np.random.default_rng(seed)
    derived = {
        "revolutions_per_step": 0.001,
        "cells": [16, 16, 16],
        "ramp_steps": 0,
        "diameter": 4.0,
        "length": 8.0,
        "impeller_diameter": 8.0,
        "particle_volume": math.pi * 4.0**2 / 4 * 8.0,
    }
    delta_w = None
    if sigma is not None:
        derived["sigma"] = sigma
        delta_w = rng.uniform(0.0, 0.02, (ROWS, 4))
        delta_w[5, 0] = 1.0  # the one far out (tN 0.5): one value in the top bin
    position = np.column_stack([np.full(4, 8.0), np.full(4, 8.0), [3.0, 3.0, 7.0, 7.0]])
    torque = rng.normal(1.0, 0.1, (ROWS, INTERVAL, 2))
    return TankRun(
        name=name,
        derived=derived,
        step=INTERVAL * np.arange(ROWS),
        revolutions=0.1 * np.arange(ROWS),
        position=np.repeat(position[None], ROWS, axis=0),
        quaternion=np.tile([0.0, 0.0, 0.0, 1.0], (ROWS, 4, 1)),
        delta_w=delta_w,
        power_number={k: np.full(ROWS, 3.0) for k in ("fluid", "solids", "total")},
        torque_steps=torque,
    )


@pytest.fixture
def close_figures():
    import matplotlib.pyplot as plt

    yield
    plt.close("all")


def test_a_rigid_run_says_its_deflection_panel_is_empty(close_figures):
    figures = tank_figures([made_up_run("rigid")], start=0.0, length=1.0)
    panel = figures["tank_height_deflection"].axes[1]
    assert not panel.lines and [t.get_text() for t in panel.texts] == [RIGID_NOTE]
    flexible = tank_figures([made_up_run("flexible", sigma=1.0)], start=0.0, length=1.0)
    assert not flexible["tank_height_deflection"].axes[1].texts  # a line there: nothing to explain


def test_runs_whose_curves_coincide_stay_apart_by_line_style(close_figures):
    """Two runs with the same heights and power numbers: every panel draws them in distinct line
    styles, and each has its legend entry."""
    runs = [made_up_run("a", sigma=1.0), made_up_run("b", sigma=10.0)]
    figures = tank_figures(runs, start=0.0, length=1.0)
    for name in ("tank_height_deflection", "tank_solids_fraction", "tank_deflection"):
        for ax in figures[name].axes:
            styles = [line.get_linestyle() for line in ax.lines]
            assert len(styles) == 2 and len(set(styles)) == 2, (name, styles)
    top = figures["tank_height_deflection"].axes[0]
    assert [t.get_text() for t in top.get_legend().get_texts()] == ["ℓ/d = 2, σ = 1", "ℓ/d = 2, σ = 10"]
    totals = [line for line in figures["tank_power_number"].axes[0].lines if line.get_label().endswith("total")]
    assert len({line.get_linestyle() for line in totals}) == 2


def test_the_log_axis_of_the_deflection_pdf_shows_its_lowest_bar(close_figures):
    run = made_up_run("flexible", sigma=1.0)
    window = run.steady(1.0, 0.0)
    _, density = deflection_pdf(run, window.rows)
    lowest = density[density > 0].min()
    assert lowest < 0.05 * density.max()  # a low bar to show
    pdf = tank_figures([run], start=0.0, length=1.0)["tank_deflection"].axes[0]
    bottom, top = pdf.get_ylim()
    assert pdf.get_yscale() == "log" and lowest < top, (lowest, top)
    assert bottom <= lowest / 2, (bottom, lowest)  # clear of the axis, not on it
