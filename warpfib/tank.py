"""Analysis of stirred-tank runs (Derksen 2020, §5.3, Figs. 9 and 11-14) from their series.h5.

Time is the paper's tN: steps times N (revolutions per step), counted from the start of the run
with the impeller's ramp; the revolutions turned (`impeller_revolutions`, θ/2π) trail it by half
the ramp (0.5 after a ramp of one revolution). Averages "after steady state" are over a window of
WINDOW_REVOLUTIONS in tN: by default the first over which ⟨z_p⟩/H and ⟨Δw⟩/d (Po in a
single-phase tank) show no significant drift (warpfib.stationary), or from a given tN on.
Per-particle series are the particle centres, orientations and Δw/d = |w(0) − w(ℓ/2)| / d
(`delta_w_magnitude`, flexible cylinders); the power numbers are the interval means the series
holds, and per step `torque_steps`. Where fibers break, the per-particle rows are one per body
slot: the slots without a body (`body_segments` 0) read as NaN, the means and pdfs are over the
bodies held, and a body of c of the n_s segments counts c / n_s of a fiber's volume.
"""

import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from warpfib import stationary, units
from warpfib.bodies import quat_rotate
from warpfib.io.rundir import SERIES_FILE

SAMPLES_ALONG, SAMPLES_ACROSS = 8, 12  # volume samples of a cylinder for the solids fraction profile
POWER_NUMBERS = {"fluid": "_fluid", "solids": "_solids", "total": ""}  # suffixes of the series' power_number*
WINDOW_REVOLUTIONS = 25.0  # the paper's averages over 25 revolutions after the steady state (§5.3)
# What Derksen (2020) finds (§5.3), written beside the figures that show it.
PAPER_TRENDS = {
    "height": "paper (Fig. 9): <z_p> -> 0.36 H for every l/d = 4 case, l/d = 6 slightly higher; steady after >= 100 revolutions",
    "deflection": "paper (Figs. 9, 12): <dw>/d grows as sigma falls; l/d = 4, sigma = 5 close to l/d = 6, sigma = 50",
    "power": "paper (Figs. 13, 14): total Po falls with sigma below 50 and is flat from 50 on; solids Po small at "
    "sigma = 5, large at sigma = 50; l/d = 6, sigma = 50 close to l/d = 4, sigma = 5",
}


@dataclass(frozen=True, eq=False)  # arrays inside: compare by identity
class TankRun:
    """The series of one tank run that the figures need (rows: outputs)."""

    name: str
    derived: dict
    step: np.ndarray
    revolutions: np.ndarray
    position: np.ndarray | None
    quaternion: np.ndarray | None
    delta_w: np.ndarray | None  # |Δw| / d, (rows, n); None for rigid particles
    power_number: dict  # "fluid", "solids", "total" -> (rows,)
    torque_steps: np.ndarray  # (rows, interval, 2) drive torque (fluid, solids) per step, NaN past the steps
    segments: np.ndarray | None = None  # (rows, slots) segments of each body where fibers break, else None

    @classmethod
    def load(cls, run_dir) -> "TankRun":
        run_dir = Path(run_dir)
        with h5py.File(run_dir / SERIES_FILE, "r") as f:
            s = f["series"]
            if "power_number" not in s:
                raise ValueError(f"{run_dir} is not a tank run: its series has no power_number")

            segments = s["body_segments"][:] if "body_segments" in s else None

            def read(name):
                return s[name][:].astype(np.float64) if name in s else None

            def per_body(name):
                return held(read(name), segments)

            derived = json.loads(f.attrs["derived"])
            if "impeller_speed" in derived:  # a series written before N was named revolutions_per_step
                derived.setdefault("revolutions_per_step", derived["impeller_speed"])
            return cls(
                name=run_dir.name,
                derived=derived,
                step=s["step"][:],
                revolutions=read("impeller_revolutions"),
                position=per_body("position"),
                quaternion=per_body("quaternion"),
                delta_w=per_body("delta_w_magnitude"),
                power_number={k: read(f"power_number{suffix}") for k, suffix in POWER_NUMBERS.items()},
                torque_steps=read("torque_steps"),
                segments=segments,
            )

    @property
    def volume_fraction(self) -> np.ndarray | float:
        """Each body's volume over a fiber's, (rows, slots) c / n_s where fibers break, else 1."""
        if self.segments is None:
            return 1.0
        return self.segments / float(self.derived["segments"])

    @property
    def time_n(self) -> np.ndarray:
        """tN per row: steps times revolutions per step."""
        return self.step * float(self.derived["revolutions_per_step"])

    @property
    def height(self) -> float:
        return float(self.derived["cells"][2])

    @property
    def sigma(self) -> float | None:
        return self.derived.get("sigma")

    @property
    def aspect(self) -> float | None:
        return self.derived["length"] / self.derived["diameter"] if "length" in self.derived else None

    def label(self) -> str:
        if self.aspect is None:
            return f"{self.name} (single phase)"
        stiffness = "rigid" if self.sigma is None else f"σ = {self.sigma:.3g}"
        return f"ℓ/d = {self.aspect:.3g}, {stiffness}"

    def indicators(self) -> dict:
        """name -> per-row series whose drift tells the steady state: ⟨z_p⟩/H and ⟨Δw⟩/d, or Po
        where there are no particles."""
        found = {}
        if self.position is not None:
            found["<z_p>/H"] = mean_height(self)
        if self.delta_w is not None:
            found["<dw>/d"] = mean_deflection(self)
        return found or {"Po": self.power_number["total"]}

    def steady(self, length: float = WINDOW_REVOLUTIONS, start: float | None = None) -> stationary.Window | None:
        """The window of `length` in tN the steady averages are over: from tN = `start` if given,
        else the first without drift in `indicators` that starts after the impeller's ramp; None
        where the run has none yet."""
        if start is not None:
            return stationary.window_at(self.time_n, start, length)
        ramp_end = self.derived["ramp_steps"] * float(self.derived["revolutions_per_step"])
        return stationary.stationary_window(self.time_n, list(self.indicators().values()), length, earliest=ramp_end)


def held(values, segments):
    """Per-body `values` (rows, slots, ...) with the slots that hold no body (`segments` 0) NaN;
    as they are where `segments` is None (fibers that do not break) or `values` None."""
    if values is None or segments is None:
        return values
    values = np.array(values, dtype=np.float64)
    values[np.asarray(segments) == 0] = np.nan
    return values


def mean_height(run: TankRun) -> np.ndarray:
    """⟨z_p⟩ / H per row (Fig. 9, top)."""
    return centre_height(run.position, run.height)


def centre_height(position, height: float, segments=None):
    """⟨z_p⟩ / H of the particle centres `position` (..., n, 3) in a tank `height` cells tall,
    over the bodies held (`segments`, per slot, where fibers break)."""
    return np.nanmean(held(position, segments)[..., 2], axis=-1) / height


def mean_deflection(run: TankRun) -> np.ndarray:
    """⟨Δw⟩ / d per row (Fig. 9, bottom)."""
    return np.nanmean(run.delta_w, axis=1)


def _finite(values) -> np.ndarray:
    """The values of the bodies held, flat."""
    values = np.ravel(values)
    return values[np.isfinite(values)]


def height_pdf(run: TankRun, rows, bins: int = 40) -> tuple:
    """(z_p/H bin centres, pdf of the particle centres' heights) over all particles and the given rows."""
    density, edges = np.histogram(
        _finite(run.position[rows][..., 2]) / run.height, bins=bins, range=(0, 1), density=True
    )
    return 0.5 * (edges[1:] + edges[:-1]), density


def steady_means(run: TankRun, window: stationary.Window) -> dict:
    """⟨z_p⟩/H, ⟨Δw⟩/d (NaN where the run has none) and Po fluid, solids and total over the window."""
    rows = window.rows
    means = {f"Po_{k}": v for k, v in mean_power_numbers(run, rows).items()}
    means["<z_p>/H"] = float(mean_height(run)[rows].mean()) if run.position is not None else float("nan")
    means["<dw>/d"] = float(mean_deflection(run)[rows].mean()) if run.delta_w is not None else float("nan")
    return means


def _volume_samples(diameter: float, length: float) -> np.ndarray:
    """Body-frame points of equal volume filling a cylinder along body x (a sunflower disc per slice)."""
    k = np.arange(SAMPLES_ACROSS)
    radius = 0.5 * diameter * np.sqrt((k + 0.5) / SAMPLES_ACROSS)
    angle = np.pi * (3.0 - np.sqrt(5.0)) * k
    x = ((np.arange(SAMPLES_ALONG) + 0.5) / SAMPLES_ALONG - 0.5) * length
    disc = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)
    return np.concatenate([np.repeat(x, SAMPLES_ACROSS)[:, None], np.tile(disc, (SAMPLES_ALONG, 1))], axis=1)


def solids_fraction_profile(run: TankRun, rows, bins: int = 48) -> tuple:
    """(z/H of the bin centres, time-averaged solids fraction φ(z)) over the given rows (Fig. 11)."""
    d = run.derived
    nx, ny, nz = d["cells"]
    samples = _volume_samples(d["diameter"], d["length"])
    edges = np.linspace(0.0, nz, bins + 1)
    counts = np.zeros(bins)
    fractions = np.broadcast_to(run.volume_fraction, run.position.shape[:2])[rows]
    for position, quaternion, fraction in zip(run.position[rows], run.quaternion[rows], fractions):
        body = np.isfinite(position[:, 2])
        # a body of c segments is the fiber's samples pressed along x1 to its length, each c / n_s of theirs
        along = samples[None] * np.stack([fraction[body], np.ones(body.sum()), np.ones(body.sum())], axis=-1)[:, None]
        z = position[body, None, 2] + quat_rotate(quaternion[body, None, :], along)[..., 2]
        counts += np.histogram(z, edges, weights=np.broadcast_to(fraction[body, None], z.shape))[0]
    sample_volume = d["particle_volume"] / len(samples)
    fraction = counts * sample_volume / (nx * ny * (nz / bins) * max(1, int(np.count_nonzero(rows))))
    return 0.5 * (edges[1:] + edges[:-1]) / nz, fraction


def deflection_pdf(run: TankRun, rows, bins: int = 40) -> tuple:
    """(Δw/d bin centres, pdf) over all particles and the given rows (Fig. 12, top)."""
    values = _finite(run.delta_w[rows])
    density, edges = np.histogram(values, bins=bins, range=(0.0, max(values.max(), 1e-12)), density=True)
    return 0.5 * (edges[1:] + edges[:-1]), density


def deflection_profile(run: TankRun, rows, bins: int = 24) -> tuple:
    """(z/H bin centres, ⟨Δw⟩/d of the particles centred in each bin; NaN where none) (Fig. 12, bottom)."""
    body = np.isfinite(run.delta_w[rows])
    z = run.position[rows][..., 2][body] / run.height
    values = run.delta_w[rows][body]
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(z, edges) - 1, 0, bins - 1)
    total, count = np.bincount(which, values, bins), np.bincount(which, minlength=bins)
    with np.errstate(invalid="ignore"):
        return 0.5 * (edges[1:] + edges[:-1]), total / count


def mean_power_numbers(run: TankRun, rows) -> dict:
    """Po fluid, solids and total averaged over the given rows (Fig. 14)."""
    return {k: float(np.nanmean(v[rows])) for k, v in run.power_number.items()}


def power_steps(run: TankRun) -> tuple:
    """(tN, Po fluid, Po solids) at every recorded step (Fig. 13)."""
    d = run.derived
    n, diameter = d["revolutions_per_step"], d["impeller_diameter"]
    steps, torque = [np.zeros(0, dtype=np.int64)], [np.zeros((0, 2))]
    for previous, step, rows in zip(run.step[:-1], run.step[1:], run.torque_steps[1:]):
        count = int(min(step - previous, len(rows)))
        steps.append(np.arange(step - count, step))
        torque.append(rows[:count])
    steps, torque = np.concatenate(steps), np.concatenate(torque)
    po = units.power_number(torque, n, diameter)
    return steps * float(n), po[:, 0], po[:, 1]
