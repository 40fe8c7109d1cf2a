"""Where a series has reached a statistically steady state, and the window averaged over there.

The criterion: over a window of `length` (in the units of t) the rows are cut into `blocks`
consecutive blocks of equal row count, and a least-squares line through the block means (t, y)
has a slope within `k` of its standard errors of zero: no significant drift. Block means, not
rows, so that rows correlated over less than a block do not shrink the standard error; the
scatter of a block mean is estimated from the median difference of successive block means, so
that neither a bend in the window (the end of a ramp: the residuals of the line would grow) nor
a single jump (the first row of a run, taken at rest) passes for noise. The steady state
starts at the first row from which the window passes for every series; averages are taken over
that window (Derksen 2020 §5.3: 25 revolutions after the steady state is reached).
"""

from dataclasses import dataclass

import numpy as np

BLOCKS = 10  # block means a window is judged by
K = 2.0  # standard errors of the slope a drift may reach and still count as none
MAD_PER_SIGMA = 0.6745  # median |x| of a standard normal x
MIN_BLOCK_ROWS = 3  # rows a block mean needs: a single row's jump would pass for scatter


@dataclass(frozen=True, eq=False)  # arrays inside: compare by identity
class Window:
    """The rows [start, end] (in the units of t) that the steady averages are over."""

    start: float
    end: float
    rows: np.ndarray  # bool, one per row of t

    def describe(self, unit: str = "tN") -> str:
        return f"{unit} = {self.start:.4g} to {self.end:.4g} ({int(np.count_nonzero(self.rows))} rows)"


def drift(t: np.ndarray, y: np.ndarray, blocks: int = BLOCKS) -> tuple:
    """(slope, its standard error) of a line through the means of `blocks` consecutive blocks of
    the finite rows of (t, y), the scatter of a block mean from the median successive difference;
    the error is inf where there are fewer than 3 blocks or fewer than MIN_BLOCK_ROWS rows a block."""
    finite = np.isfinite(y)
    t, y = t[finite], y[finite]
    if blocks < 3 or len(t) < MIN_BLOCK_ROWS * blocks:
        return float("nan"), float("inf")
    parts = np.array_split(np.arange(len(t)), blocks)
    tb = np.array([t[p].mean() for p in parts])
    yb = np.array([y[p].mean() for p in parts])
    dt = tb - tb.mean()
    slope = float(dt @ (yb - yb.mean()) / (dt @ dt))
    scatter = np.median(np.abs(np.diff(yb))) / (MAD_PER_SIGMA * np.sqrt(2.0))
    return slope, float(scatter / np.sqrt(dt @ dt))


def is_flat(t: np.ndarray, y: np.ndarray, blocks: int = BLOCKS, k: float = K) -> bool:
    """Whether (t, y) has no significant drift: |slope| <= k standard errors."""
    slope, error = drift(t, y, blocks)
    return bool(np.isfinite(error) and abs(slope) <= k * error)


def window_at(t: np.ndarray, start: float, length: float) -> Window | None:
    """The rows from `start` over `length`; None if the series ends before start + length."""
    if len(t) == 0 or t[-1] < start + length * (1.0 - 1e-9):
        return None
    return Window(start, start + length, (t >= start) & (t <= start + length * (1.0 + 1e-12)))


def stationary_window(
    t: np.ndarray, series, length: float, blocks: int = BLOCKS, k: float = K, earliest: float = -np.inf
) -> Window | None:
    """The first window of `length`, starting at `earliest` or later, over which every one of
    `series` (arrays along t) is flat (`is_flat`); None where there is none ("not stationary yet")."""
    t = np.asarray(t, dtype=np.float64)
    for start in t[t >= earliest]:
        window = window_at(t, start, length)
        if window is None:
            return None
        if all(is_flat(t[window.rows], np.asarray(y)[window.rows], blocks, k) for y in series):
            return window
    return None
