"""Expected error and run time of a scene, read from the measured table of tools/tradeoff.py
(warpfib/data/tradeoff.json): what `warpfib check` prints.

A scene is matched to the reference problem it resembles: a tank to the single-phase tank (Po),
free particles under gravity to the settling cylinder (Re_s), a clamped fiber in a held flow to
the micro channel (tip deflection), fixed particles in a held flow to the sphere in a periodic
array (drag). Its error is read from the measured runs of that problem with the scene's knobs
(forcing iterations, marker spacing, storage; the nearest measured tau; of one device and box,
so that all share one reference: those measured nearest the scene's d), interpolated in log d
between the measured diameters that bracket the scene's (the nearest outside them); the band
is the errors at those diameters. Its run time is run.steps at the ms per step of a
least-squares fit ms/step = a cells + b markers to the runs of that problem on the named device
(to all runs there if it has fewer than MIN_FITTED).
"""

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warpfib.preflight import estimated_markers

TABLE_PATH = Path(__file__).resolve().parent / "data" / "tradeoff.json"
TANK_D_PER_D = 170.07 / 12.0  # the paper's tank: D = 14.17 d (warpfib.units.tank_lattice)
MIN_FITTED = 3  # runs of a problem its own cost model needs (two coefficients and a check)


def run_key(run: dict) -> tuple:
    """What makes two measured runs the same run (a newer one replaces an older one)."""
    return (run["device"], run["problem"], run["box"], run["d"], run["preset"], json.dumps(run["knobs"], sort_keys=True))


def load_table(path=TABLE_PATH) -> list:
    return json.loads(Path(path).read_text())["runs"] if Path(path).is_file() else []


def problem_of(scene) -> str | None:
    """The reference problem a scene resembles, or None."""
    if scene.impeller is not None:
        return "tank"
    p = scene.particles
    if p is None:
        return None
    if p.motion == "free" and any(scene.gravity):
        return "settling"
    if p.clamp and scene.flow is not None:
        return "fiber"
    if p.motion == "fixed" and scene.flow is not None:
        return "sphere"
    return None


def _same_knobs(run: dict, scene) -> bool:
    return (
        run["iterations"] == scene.forcing.iterations
        and math.isclose(run["spacing"], scene.forcing.marker_spacing)
        and run["storage"] == scene.fluid.storage
    )


@dataclass(frozen=True)
class ErrorBand:
    """The expected |error| of the scene's reference quantity at its d (interpolated) and the
    errors measured at the diameters that bracket it (low, high), on `device` at tau."""

    problem: str
    quantity: str
    d: float
    value: float
    low: float
    high: float
    measured_d: tuple
    tau: float
    device: str
    box: str | None

    def line(self, scene) -> str:
        at = " and ".join(f"{m:g}" for m in self.measured_d)
        band = f"{100 * self.low:.2g} % measured at d = {at}" if self.low == self.high else (
            f"{100 * self.low:.2g}-{100 * self.high:.2g} % measured at d = {at}"
        )  # fmt: skip
        runs = f"{self.problem} runs" + (f" in the {self.box} box" if self.box else "")
        return (
            f"expected {self.quantity} error ≈ {100 * self.value:.2g} % at d = {self.d:.3g} ({band}; {runs} at tau = "
            f"{self.tau:g} with {_knobs(scene)}, on {self.device})"
        )


def _knobs(scene) -> str:
    return (
        f"forcing.iterations = {scene.forcing.iterations}, forcing.marker_spacing = {scene.forcing.marker_spacing:g}, "
        f'fluid.storage = "{scene.fluid.storage}"'
    )


def expected_error(scene, runs: list) -> ErrorBand:
    """The error band of the scene from the measured runs; LookupError saying why there is none."""
    problem = problem_of(scene)
    if problem is None:
        raise LookupError("no measured reference problem matches this scene")
    matching = [r for r in runs if r["problem"] == problem and "error" in r and _same_knobs(r, scene)]
    if not matching:
        raise LookupError(f"no {problem} run measured with {_knobs(scene)}")
    # one device's runs in one box, scored against one reference: the group measured nearest the
    # scene's d, and of those the one that reaches the finest d
    d = resolution(scene)
    groups = {}
    for r in matching:
        groups.setdefault((r["device"], r["box"]), []).append(r)
    matching = min(groups.values(), key=lambda g: (min(abs(math.log(r["d"] / d)) for r in g), -max(r["d"] for r in g)))
    tau = min({r["tau"] for r in matching}, key=lambda t: abs(math.log((t - 0.5) / (scene.fluid.tau - 0.5))))
    by_d = {}
    for r in matching:
        if r["tau"] == tau:
            by_d.setdefault(r["d"], []).append(abs(r["error"]))
    errors = {d: float(np.mean(e)) for d, e in sorted(by_d.items())}
    below, above = [m for m in errors if m <= d], [m for m in errors if m >= d]
    low, high = (below[-1] if below else above[0]), (above[0] if above else below[-1])
    if low == high:
        value = errors[low]
    else:  # a power law between the two
        f = math.log(d / low) / math.log(high / low)
        value = math.exp((1 - f) * math.log(max(errors[low], 1e-9)) + f * math.log(max(errors[high], 1e-9)))
    pair = (errors[low], errors[high])
    return ErrorBand(
        problem, matching[0]["quantity"], d, value, min(pair), max(pair), tuple(sorted({low, high})), tau,
        matching[0]["device"], matching[0]["box"],
    )  # fmt: skip


def resolution(scene) -> float:
    """The scene's d in cells: in a tank the impeller diameter over the paper's D/d (the tank runs
    are scaled so), else the particle diameter."""
    if scene.impeller is not None:
        return scene.impeller.diameter / TANK_D_PER_D
    return scene.particles.diameter


def cost_model(runs: list, device: str, problem=None) -> tuple:
    """((a, b), runs fitted to): ms/step = a cells + b markers, fitted to the runs of `problem` on
    `device` where there are at least MIN_FITTED, else to all runs there; LookupError if none
    ran there."""
    mine = [r for r in runs if r["device"] == device and "ms_per_step" in r]
    if not mine:
        measured = sorted({r["device"] for r in runs})
        raise LookupError(f"nothing measured on {device} (measured on: {', '.join(measured) or 'none'})")
    same = [r for r in mine if r["problem"] == problem]
    mine = same if len(same) >= MIN_FITTED else mine
    design = np.array([[r["cells"], r["markers"]] for r in mine], dtype=np.float64)
    ms = np.array([r["ms_per_step"] for r in mine])
    coefficients, *_ = np.linalg.lstsq(design, ms, rcond=None)
    if coefficients[1] < 0.0:  # markers explain nothing here: cells alone
        coefficients = np.array([ms @ design[:, 0] / (design[:, 0] @ design[:, 0]), 0.0])
    return tuple(coefficients), mine


def lines(scene, device: str, runs=None) -> list:
    """What `warpfib check` prints: the expected error band and the run time of run.steps steps
    on `device` (a Warp device name)."""
    runs = load_table() if runs is None else runs
    markers = 0 if scene.particles is None else estimated_markers(scene.particles, scene.forcing.marker_spacing)
    try:
        error = expected_error(scene, runs).line(scene)
    except LookupError as why:
        error = f"expected error: {why} (tools/tradeoff.py)"
    try:
        (a, b), fitted = cost_model(runs, device, problem_of(scene))
        ms = a * scene.domain.volume + b * markers
        kinds = " and ".join(sorted({r["problem"] for r in fitted}))
        time = (
            f"expected run time ≈ {_duration(1e-3 * ms * scene.steps)} on {device} ({scene.steps} steps at ≈ {ms:.3g} ms "
            f"a step, fitted to {len(fitted)} measured {kinds} runs there)"
        )  # fmt: skip
    except LookupError as why:
        time = f"expected run time: {why}"
    return [error, time]


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.2g} s"
    if seconds < 7200:
        return f"{seconds / 60:.2g} min"
    return f"{seconds / 3600:.3g} h"
