"""`warpfib plot RUN_DIR`: PNG plots of a run's series, written to RUN_DIR/plots."""

from pathlib import Path

import h5py
import numpy as np

from warpfib.io.atomic import reason

LABELS = {"settling_reynolds": "settling Reynolds number $Re_s$", "height": "centre height $z_p$ (cells)"}
MAX_CURVES = 5  # more particles than this are plotted as their mean


def _curves(series) -> dict:
    curves = {}
    if "settling_reynolds" in series:
        curves["settling_reynolds"] = series["settling_reynolds"][:]
    if "position" in series:
        curves["height"] = series["position"][:, :, 2]
    return curves


def plot_run(run_dir) -> list:
    """One PNG per available series against simulated time, also of a run still writing;
    returns the paths. ValueError (one line) where there is no series to plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    series_path = run_dir / "series.h5"
    if not series_path.is_file():
        raise ValueError(f"{run_dir}: no series.h5 here (is it a run directory?)")
    try:
        f = h5py.File(series_path, "r")
    except OSError as err:
        raise ValueError(f"{series_path} cannot be read: {err}") from None
    out = run_dir / "plots"
    paths = []
    with f:
        if "series/step" not in f or not len(f["series/step"]):
            raise ValueError(f"{series_path} has no rows yet")
        try:
            out.mkdir(exist_ok=True)
        except OSError as err:
            raise ValueError(f"cannot write {out}: {reason(err)}") from None
        series, nu = f["series"], float(f.attrs["viscosity"])
        t = series["time"][:]
        d = float(f.attrs["diameter"]) if "diameter" in f.attrs else None
        scale, xlabel = (nu / d**2, r"$t\nu/d^2$") if d else (1.0, "time (steps)")
        for name, values in _curves(series).items():
            fig, ax = plt.subplots(figsize=(5, 3.2))
            if values.shape[1] <= MAX_CURVES:
                for i in range(values.shape[1]):
                    ax.plot(t * scale, values[:, i], label=f"particle {i}")
                ax.legend(fontsize="small")
            else:
                ax.plot(t * scale, np.mean(values, axis=1), label="mean over particles")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(LABELS[name])
            fig.tight_layout()
            path = out / f"{name}.png"
            fig.savefig(path, dpi=120)
            plt.close(fig)
            paths.append(path)
    return paths
