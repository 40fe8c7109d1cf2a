"""`warpfib plot RUN_DIR`: PNG plots of a run's series, written to RUN_DIR/plots."""

from pathlib import Path

import numpy as np

from warpfib.io.atomic import reason
from warpfib.io.hdf5 import reading_series
from warpfib.io.rundir import PLOTS_FOLDER, SERIES_FILE

LABELS = {
    "settling_reynolds": "settling Reynolds number $Re_s$",
    "height": "centre height $z_p$ (cells)",
    "bending_strain": r"largest joint strain $\kappa d/2$",
}
MAX_CURVES = 5  # more particles than this are plotted as their mean, or as SUMMARIES says
# over the bodies held (the NaN of a breakage run's empty slots left out)
SUMMARIES = {"bending_strain": ("largest of the particles", np.nanmax)}  # what breaking a fiber would go by
# one per curve of a figure, so that curves lying on each other still show (and match their legend entries)
LINE_STYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)))
RIGID_NOTE = "rigid particles: no deflection"


def _style(k: int):
    return LINE_STYLES[k % len(LINE_STYLES)]


def _curves(series) -> dict:
    curves = {}
    if "settling_reynolds" in series:
        curves["settling_reynolds"] = series["settling_reynolds"][:]
    if "position" in series:
        curves["height"] = series["position"][:, :, 2]
    if "bending_strain_max" in series:
        curves["bending_strain"] = series["bending_strain_max"][:]
    if "body_segments" in series:  # one column per body slot: those without a body are left out
        from warpfib.tank import held

        segments = series["body_segments"][:]
        curves = {name: held(values, segments) for name, values in curves.items()}
    return curves


def breakage_rows(t, times=None) -> list:
    """The rows whose length histograms the breakage figure shows: those nearest `times` (in
    the unit of `t`), else the first, middle and last; each once, in order."""
    t = np.asarray(t, dtype=np.float64)
    if times is None:
        chosen = [0, len(t) // 2, len(t) - 1]
    else:
        chosen = sorted(int(np.argmin(np.abs(t - time))) for time in times)
    return list(dict.fromkeys(chosen))


def breakage_figure(t, tn: bool, bodies, mean_length, distribution, times=None):
    """The bodies held and their mean length (segments, and as a fraction of the fiber length
    l = n_s segments) against time `t` (tN if `tn`, else steps), and the bodies per length in
    segments at the rows `breakage_rows(t, times)` picks. distribution: (rows, n_s + 1) bodies
    of each length."""
    import matplotlib.pyplot as plt

    xlabel, when = ("$tN$", "$tN$ = {:.4g}") if tn else ("time (steps)", "step {:.0f}")
    segments = distribution.shape[1] - 1
    fig, axes = plt.subplots(3, 1, figsize=(5, 7.5))
    axes[0].plot(t, bodies)
    axes[0].set_ylabel("bodies")
    axes[1].plot(t, mean_length)
    axes[1].set_ylabel("mean length (segments)")
    fraction = axes[1].secondary_yaxis("right", functions=(lambda c: c / segments, lambda f: f * segments))
    fraction.set_ylabel(r"mean length / $\ell$")
    for ax in axes[:2]:
        ax.set_xlabel(xlabel)
    lengths = np.arange(1, segments + 1)
    for k, row in enumerate(breakage_rows(t, times)):
        axes[2].step(lengths, distribution[row, 1:], where="mid", ls=_style(k), label=when.format(t[row]))
    axes[2].set_xlabel("length (segments)")
    axes[2].set_ylabel("bodies")
    axes[2].legend(fontsize="small")
    fig.tight_layout()
    return fig


def plot_run(run_dir, start=None, window=None, times=None) -> list:
    """One PNG per available series against simulated time, also of a run still writing, a
    tank run's figures (`plot_tank`, over the steady window of `window` revolutions of tN
    from tN = `start`, by default as warpfib.tank finds it) and where fibers break
    breakage.png (`breakage_figure`, its histograms at `times`, tN with an impeller, else
    steps); returns the paths. ValueError (one line) where there is no series to plot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    series_path = run_dir / SERIES_FILE
    if not series_path.is_file():
        raise ValueError(f"{run_dir}: no {SERIES_FILE} here (is it a run directory?)")
    out = run_dir / PLOTS_FOLDER
    paths = []
    with reading_series(series_path) as f:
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
                    ax.plot(t * scale, values[:, i], ls=_style(i), label=f"particle {i}")
                ax.legend(fontsize="small")
            else:
                label, summary = SUMMARIES.get(name, ("mean over particles", np.nanmean))
                ax.plot(t * scale, summary(values, axis=1), label=label)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(LABELS[name])
            fig.tight_layout()
            path = out / f"{name}.png"
            fig.savefig(path, dpi=120)
            plt.close(fig)
            paths.append(path)
        tank = "power_number" in series
        if "breaks" in series:
            step = series["step"][:]
            x = step * float(f.attrs["revolutions_per_step"]) if tank else step
            fig = breakage_figure(
                x, tank, series["fiber_count"][:], series["mean_length"][:], series["length_distribution"][:], times
            )
            path = out / "breakage.png"
            fig.savefig(path, dpi=120)
            plt.close(fig)
            paths.append(path)
    if tank:
        from warpfib.tank import TankRun

        paths += plot_tank([TankRun.load(run_dir)], out, start, window)
    return paths


def plot_tank(runs, out, start=None, length=None) -> list:
    """The tank figures of `tank_figures` as PNGs in `out`; returns their paths."""
    import matplotlib.pyplot as plt

    paths = []
    for name, fig in tank_figures(runs, start, length).items():
        path = Path(out) / f"{name}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
    return paths


def tank_figures(runs, start=None, length=None) -> dict:
    """The paper's tank figures for one or more runs (warpfib.tank) against tN: ⟨z_p⟩/H and
    ⟨Δw⟩/d (Fig. 9), and over each run's steady window (`TankRun.steady(length, start)`; runs
    without one are left out there) φ(z) (Fig. 11), the pdf of z_p/H, the pdf of Δw/d and ⟨Δw⟩/d
    against z (Fig. 12), Po per step (Fig. 13) and, for more than one run, the mean Po fluid,
    solids and total against σ (Fig. 14); the paper's trends written beneath. Each run has its
    own line style. Returns name -> matplotlib Figure."""
    import textwrap

    import matplotlib.pyplot as plt

    from warpfib import tank

    figures = {}
    length = tank.WINDOW_REVOLUTIONS if length is None else length
    styles = {id(r): _style(k) for k, r in enumerate(runs)}
    windows = {id(r): r.steady(length, start) for r in runs}
    particles = [r for r in runs if r.position is not None]
    flexible = [r for r in particles if r.delta_w is not None]
    steady = [r for r in runs if windows[id(r)] is not None]

    def keep(fig, name, trend=None):
        fig.tight_layout()
        if trend:
            fig.subplots_adjust(bottom=fig.subplotpars.bottom + 0.12)
            fig.text(0.02, 0.01, textwrap.fill(tank.PAPER_TRENDS[trend], 80), fontsize=6.5, va="bottom")
        figures[name] = fig

    def label(r):
        return r.label() + ("" if windows[id(r)] is not None else " (not stationary yet)")

    def shade(ax, r, color):
        window = windows[id(r)]
        if window is not None:
            ax.axvspan(window.start, window.end, color=color, alpha=0.12)

    if particles:
        fig, axes = plt.subplots(2, 1, figsize=(5, 5.6), sharex=True)
        for r in particles:
            line = axes[0].plot(r.time_n, tank.mean_height(r), ls=styles[id(r)], label=label(r))[0]
            shade(axes[0], r, line.get_color())
        for r in flexible:
            line = axes[1].plot(r.time_n, tank.mean_deflection(r), ls=styles[id(r)], label=label(r))[0]
            shade(axes[1], r, line.get_color())
        if len(flexible) < len(particles):  # a rigid run has no line here: say why
            axes[1].text(
                0.5,
                0.5 if not flexible else 0.9,
                RIGID_NOTE,
                transform=axes[1].transAxes,
                ha="center",
                va="center",
                fontsize="small",
                color="0.4",
            )
        axes[0].set_ylabel(r"$\langle z_p \rangle / H$")
        axes[1].set_ylabel(r"$\langle \Delta w \rangle / d$")
        axes[1].set_xlabel("$tN$ (shaded: the steady window averaged over)")
        axes[0].legend(fontsize="x-small", loc="lower right")  # "best" is slow over thousands of rows
        keep(fig, "tank_height_deflection", "height")
    if any(r in steady for r in particles):
        fig, axes = plt.subplots(1, 2, figsize=(7, 4.6))
        for r in (r for r in particles if r in steady):
            z, phi = tank.solids_fraction_profile(r, windows[id(r)].rows)
            axes[0].plot(phi, z, ls=styles[id(r)], label=r.label())
            z, density = tank.height_pdf(r, windows[id(r)].rows)
            axes[1].plot(density, z, ls=styles[id(r)], label=r.label())
        axes[0].set_xlabel(r"solids fraction $\phi$")
        axes[1].set_xlabel("pdf of $z_p / H$")
        axes[0].set_ylabel("$z / H$")
        axes[0].legend(fontsize="x-small")
        keep(fig, "tank_solids_fraction", "height")
    if any(r in steady for r in flexible):
        fig, axes = plt.subplots(2, 1, figsize=(5, 6.4))
        smallest = np.inf  # the lowest bar, which the log axis must show
        for r in (r for r in flexible if r in steady):
            rows = windows[id(r)].rows
            centres, density = tank.deflection_pdf(r, rows)
            axes[0].semilogy(centres, density, ls=styles[id(r)], label=r.label())
            smallest = min(smallest, density[density > 0].min(initial=np.inf))
            z, mean = tank.deflection_profile(r, rows)
            axes[1].plot(z, mean, marker="o", ls=styles[id(r)], label=r.label())
        if np.isfinite(smallest):
            axes[0].set_ylim(bottom=smallest / 2)
        axes[0].set_xlabel(r"$\Delta w / d$")
        axes[0].set_ylabel("pdf")
        axes[1].set_xlabel("$z / H$")
        axes[1].set_ylabel(r"$\langle \Delta w \rangle / d$")
        axes[0].legend(fontsize="x-small")
        keep(fig, "tank_deflection", "deflection")
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for r in runs:
        time_n, fluid, solids = tank.power_steps(r)
        line = ax.plot(time_n, fluid + solids, lw=0.8, ls=styles[id(r)], label=f"{label(r)}: total")[0]
        ax.plot(time_n, fluid, lw=0.6, ls="--", color=line.get_color(), label="fluid")
        ax.plot(time_n, solids, lw=0.6, ls=":", color=line.get_color(), label="solids")
    ax.set_xlabel("$tN$")
    ax.set_ylabel("Po")
    ax.legend(fontsize="x-small", ncol=2, loc="upper right")
    keep(fig, "tank_power_number", "power")
    stiff = [r for r in flexible if r.sigma is not None and r in steady]
    if len(stiff) > 1:
        fig, ax = plt.subplots(figsize=(5, 4))
        for aspect, fill in zip(sorted({r.aspect for r in stiff}), ("none", "full")):
            group = sorted((r for r in stiff if r.aspect == aspect), key=lambda r: r.sigma)
            sigma = [r.sigma for r in group]
            means = [tank.steady_means(r, windows[id(r)]) for r in group]
            for key, marker in (("total", "o"), ("fluid", "s"), ("solids", "^")):
                ax.semilogx(
                    sigma,
                    [m[f"Po_{key}"] for m in means],
                    marker=marker,
                    fillstyle=fill,
                    label=f"ℓ/d = {aspect:.3g}, {key}",
                )
        ax.set_xlabel(r"$\sigma$")
        ax.set_ylabel(r"time-averaged Po")
        ax.legend(fontsize="x-small")
        keep(fig, "tank_power_against_sigma", "power")
    return figures
