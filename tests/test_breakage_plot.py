"""`warpfib plot` of runs whose fibers break: breakage.png, its rows and what it draws, on
series written here."""

import matplotlib
import numpy as np
import pytest
from test_breakage_outputs import ROWS, SEGMENTS, tank_series

from warpfib.cli import main
from warpfib.io.hdf5 import SeriesFile
from warpfib.plot import breakage_figure, breakage_rows, plot_run

matplotlib.use("Agg")


@pytest.fixture
def close_figures():
    import matplotlib.pyplot as plt

    yield
    plt.close("all")


def test_the_histograms_are_at_the_first_middle_and_last_rows_or_nearest_the_times_asked():
    t = np.array([0.0, 10.0, 20.0, 30.0, 40.0])
    assert breakage_rows(t) == [0, 2, 4]
    assert breakage_rows(t, [31.0, 4.0, 29.0]) == [0, 3]
    assert breakage_rows(t[:1]) == [0]


def test_the_figure_draws_the_rows_it_is_given(close_figures):
    t = np.array([0.0, 10.0, 20.0])
    distribution = np.stack([row["length_distribution"] for row in ROWS])
    bodies = [row["fiber_count"] for row in ROWS]
    mean = [row["mean_length"] for row in ROWS]
    fig = breakage_figure(t, False, bodies, mean, distribution, times=[12.0])
    count, length, histogram = fig.axes[:3]
    np.testing.assert_array_equal(count.lines[0].get_ydata(), [2, 3, 5])
    np.testing.assert_allclose(length.lines[0].get_ydata(), [3.0, 2.0, 1.2])
    (line,) = histogram.lines
    np.testing.assert_array_equal(line.get_xdata(), np.arange(1, SEGMENTS + 1))
    np.testing.assert_array_equal(line.get_ydata(), [1, 1, 1])  # row 1: bodies of 1, 2 and 3 segments
    assert histogram.get_legend().get_texts()[0].get_text() == "step 10"
    (fraction,) = length.child_axes  # the secondary axis: mean length over l = n_s segments
    assert fraction.get_ylabel() == r"mean length / $\ell$"
    fig.canvas.draw()
    np.testing.assert_allclose(fraction.get_ylim(), np.array(length.get_ylim()) / SEGMENTS)


def test_plot_of_a_run_that_breaks_writes_breakage_png(tmp_path, capsys):
    series = SeriesFile(tmp_path / "series.h5", "scene", {"viscosity": 0.1, "diameter": 2.0}, ROWS[0], breakage=True)
    for row in ROWS:
        series.append(row)
    paths = plot_run(tmp_path)
    assert tmp_path / "plots" / "breakage.png" in paths and tmp_path / "plots" / "height.png" in paths
    assert main(["plot", str(tmp_path), "--times", "20"]) == 0
    assert "breakage.png" in capsys.readouterr().out


def test_a_tank_that_breaks_plots_against_tn(tmp_path, close_figures, monkeypatch):
    tank_series(tmp_path, ROWS)
    drawn = {}
    real = breakage_figure

    def spy(t, tn, *rest):
        drawn["t"], drawn["tn"] = np.array(t), tn
        return real(t, tn, *rest)

    monkeypatch.setattr("warpfib.plot.breakage_figure", spy)
    paths = plot_run(tmp_path, times=[0.09])
    assert tmp_path / "plots" / "breakage.png" in paths
    assert drawn["tn"] and drawn["t"] == pytest.approx([0.0, 0.1, 0.2])
