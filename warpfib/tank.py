"""Analysis of stirred-tank runs (Derksen 2020, §5.3, Figs. 9 and 11-14) from their series.h5.

Averages "after steady state" are over the output rows from `from_revolution` on (default: the
second half of the revolutions turned). Per-particle series are the particle centres,
orientations and Δw/d = |w(0) − w(ℓ/2)| / d (`delta_w_magnitude`, flexible cylinders); the
power numbers are the interval means the series holds, and per step `torque_steps`.
"""

import json
import math
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np

from warpfib import units
from warpfib.bodies import quat_rotate
from warpfib.impeller import turned

SAMPLES_ALONG, SAMPLES_ACROSS = 8, 12  # volume samples of a cylinder for the solids fraction profile
POWER_NUMBERS = {"fluid": "_fluid", "solids": "_solids", "total": ""}  # suffixes of the series' power_number*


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

    @classmethod
    def load(cls, run_dir) -> "TankRun":
        run_dir = Path(run_dir)
        with h5py.File(run_dir / "series.h5", "r") as f:
            s = f["series"]
            if "power_number" not in s:
                raise ValueError(f"{run_dir} is not a tank run: its series has no power_number")

            def read(name):
                return s[name][:].astype(np.float64) if name in s else None

            return cls(
                name=run_dir.name,
                derived=json.loads(f.attrs["derived"]),
                step=s["step"][:],
                revolutions=read("impeller_revolutions"),
                position=read("position"),
                quaternion=read("quaternion"),
                delta_w=read("delta_w_magnitude"),
                power_number={k: read(f"power_number{suffix}") for k, suffix in POWER_NUMBERS.items()},
                torque_steps=read("torque_steps"),
            )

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

    def steady(self, from_revolution: float | None = None) -> np.ndarray:
        """Rows from `from_revolution` on [half the revolutions turned]."""
        start = 0.5 * self.revolutions[-1] if from_revolution is None else from_revolution
        return self.revolutions >= start


def mean_height(run: TankRun) -> np.ndarray:
    """⟨z_p⟩ / H per row (Fig. 9, top)."""
    return run.position[..., 2].mean(axis=1) / run.height


def mean_deflection(run: TankRun) -> np.ndarray:
    """⟨Δw⟩ / d per row (Fig. 9, bottom)."""
    return run.delta_w.mean(axis=1)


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
    for position, quaternion in zip(run.position[rows], run.quaternion[rows]):
        z = position[:, None, 2] + quat_rotate(quaternion[:, None, :], samples[None])[..., 2]
        counts += np.histogram(z, edges)[0]
    sample_volume = d["particle_volume"] / len(samples)
    fraction = counts * sample_volume / (nx * ny * (nz / bins) * max(1, int(np.count_nonzero(rows))))
    return 0.5 * (edges[1:] + edges[:-1]) / nz, fraction


def deflection_pdf(run: TankRun, rows, bins: int = 40) -> tuple:
    """(Δw/d bin centres, pdf) over all particles and the given rows (Fig. 12, top)."""
    values = run.delta_w[rows].ravel()
    density, edges = np.histogram(values, bins=bins, range=(0.0, max(values.max(), 1e-12)), density=True)
    return 0.5 * (edges[1:] + edges[:-1]), density


def deflection_profile(run: TankRun, rows, bins: int = 24) -> tuple:
    """(z/H bin centres, ⟨Δw⟩/d of the particles centred in each bin; NaN where none) (Fig. 12, bottom)."""
    z = run.position[rows][..., 2].ravel() / run.height
    values = run.delta_w[rows].ravel()
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(z, edges) - 1, 0, bins - 1)
    total, count = np.bincount(which, values, bins), np.bincount(which, minlength=bins)
    with np.errstate(invalid="ignore"):
        return 0.5 * (edges[1:] + edges[:-1]), total / count


def mean_power_numbers(run: TankRun, rows) -> dict:
    """Po fluid, solids and total averaged over the given rows (Fig. 14)."""
    return {k: float(np.nanmean(v[rows])) for k, v in run.power_number.items()}


def power_steps(run: TankRun) -> tuple:
    """(revolutions, Po fluid, Po solids) at every recorded step (Fig. 13)."""
    d = run.derived
    n, diameter = d["impeller_speed"], d["impeller_diameter"]
    settings = SimpleNamespace(speed=n, ramp_steps=d["ramp_steps"])
    steps, torque = [np.zeros(0, dtype=np.int64)], [np.zeros((0, 2))]
    for previous, step, rows in zip(run.step[:-1], run.step[1:], run.torque_steps[1:]):
        count = int(min(step - previous, len(rows)))
        steps.append(np.arange(step - count, step))
        torque.append(rows[:count])
    steps, torque = np.concatenate(steps), np.concatenate(torque)
    revolutions = np.array([turned(settings, s) for s in steps]) / (2.0 * math.pi)
    po = units.power_number(torque, n, diameter)
    return revolutions, po[:, 0], po[:, 1]
