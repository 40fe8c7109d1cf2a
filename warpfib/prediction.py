"""Expected error and run time of a scene, read from the measured table of tools/tradeoff.py
(warpfib/data/tradeoff.json): what `warpfib check` prints.

A scene is matched to the reference problem it resembles: a tank to the single-phase tank (Po),
free particles under gravity to the settling cylinder (Re_s), a clamped fiber in a held flow to
the micro channel (tip deflection), fixed particles in a held flow to the sphere in a periodic
array (drag). Its error is read from the measured runs of that problem with the scene's knobs
(forcing iterations, marker spacing, storage; the nearest measured tau; of one device and box,
so that all share one reference: those measured nearest the scene's d), interpolated in log d
between the measured diameters that bracket the scene's; the band is the errors at those
diameters. Its run time is run.steps at the ms per step of a least-squares fit ms/step =
a cells + b markers to at least MIN_FITTED runs of that problem on the named device.

Nothing is extrapolated: a scene whose d (a tank's impeller diameter D), tau, cells or markers
lie more than a factor NEAR outside the measured range gets "no measured runs near ..." instead
of a number.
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
NEAR = 1.25  # how far past the measured range (a factor) a scene still counts as near it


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


def _near(value: float, measured) -> bool:
    """Whether `value` lies within the measured range, widened by the factor NEAR."""
    measured = list(measured)
    return min(measured) / NEAR <= value <= max(measured) * NEAR


def _scale_name(problem: str) -> tuple:
    """(name, cells per d) of the length a problem's runs are told apart by: a tank's impeller
    diameter D (its runs are single-phase: no particle d), else the particle diameter d."""
    return ("D", TANK_D_PER_D) if problem == "tank" else ("d", 1.0)


def _lengths(problem: str, ds) -> str:
    name, per_d = _scale_name(problem)
    return f"{name} = " + " and ".join(f"{per_d * m:.3g}" for m in sorted(ds))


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
        at = _lengths(self.problem, self.measured_d)
        band = (
            f"{100 * self.low:.2g} % measured at {at}"
            if self.low == self.high
            else (f"{100 * self.low:.2g}-{100 * self.high:.2g} % measured at {at}")
        )
        runs = f"{self.problem} runs" + (f" in the {self.box} box" if self.box else "")
        name, per_d = _scale_name(self.problem)
        return (
            f"expected {self.quantity} error ≈ {100 * self.value:.2g} % at {name} = {per_d * self.d:.3g} ({band}; {runs} "
            f"at tau = {self.tau:g} with {_knobs(scene)}, on {self.device})"
        )


def _knobs(scene) -> str:
    return (
        f"forcing.iterations = {scene.forcing.iterations}, forcing.marker_spacing = {scene.forcing.marker_spacing:g}, "
        f'fluid.storage = "{scene.fluid.storage}"'
    )


def expected_error(scene, runs: list) -> ErrorBand:
    """The error band of the scene from the measured runs; LookupError saying why there is none
    (also where the scene's d or tau is not near the measured ones)."""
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
    name, per_d = _scale_name(problem)
    measured = {r["d"] for r in matching}
    if not _near(d, measured):
        raise LookupError(
            f"no measured {problem} runs near {name} = {per_d * d:.3g} (measured at {_lengths(problem, measured)})"
        )
    taus = {r["tau"] for r in matching}
    if not _near(scene.fluid.tau - 0.5, [t - 0.5 for t in taus]):
        listed = ", ".join(f"{t:g}" for t in sorted(taus))
        raise LookupError(f"no measured {problem} runs near tau = {scene.fluid.tau:g} (measured at tau = {listed})")
    tau = min(taus, key=lambda t: abs(math.log((t - 0.5) / (scene.fluid.tau - 0.5))))
    by_d = {}
    for r in matching:
        if r["tau"] == tau:
            by_d.setdefault(r["d"], []).append(abs(r["error"]))
    errors = {d: float(np.mean(e)) for d, e in sorted(by_d.items())}
    if not _near(d, errors):
        raise LookupError(
            f"no measured {problem} runs near {name} = {per_d * d:.3g} at tau = {tau:g} "
            f"(measured there at {_lengths(problem, errors)})"
        )
    below, above = [m for m in errors if m <= d], [m for m in errors if m >= d]
    low, high = (below[-1] if below else above[0]), (above[0] if above else below[-1])
    if low == high:
        value = errors[low]
    else:  # a power law between the two
        f = math.log(d / low) / math.log(high / low)
        value = math.exp((1 - f) * math.log(max(errors[low], 1e-9)) + f * math.log(max(errors[high], 1e-9)))
    pair = (errors[low], errors[high])
    return ErrorBand(
        problem,
        matching[0]["quantity"],
        d,
        value,
        min(pair),
        max(pair),
        tuple(sorted({low, high})),
        tau,
        matching[0]["device"],
        matching[0]["box"],
    )


def resolution(scene) -> float:
    """The scene's d in cells: in a tank the impeller diameter over the paper's D/d (the tank runs
    are scaled so), else the particle diameter."""
    if scene.impeller is not None:
        return scene.impeller.diameter / TANK_D_PER_D
    return scene.particles.diameter


def cost_model(runs: list, device: str, problem: str, cells: float, markers: float) -> tuple:
    """((a, b), runs fitted to): ms/step = a cells + b markers, fitted to the runs of `problem` on
    `device`; LookupError unless there are at least MIN_FITTED of them and `cells` and `markers`
    lie near their measured ranges."""
    mine = [r for r in runs if r["device"] == device and "ms_per_step" in r]
    if not mine:
        measured = sorted({r["device"] for r in runs})
        raise LookupError(f"nothing measured on {device} (measured on: {', '.join(measured) or 'none'})")
    mine = [r for r in mine if r["problem"] == problem]
    if len(mine) < MIN_FITTED:
        raise LookupError(f"{len(mine)} {problem} runs measured on {device}; a speed estimate needs {MIN_FITTED}")
    measured_cells, measured_markers = [r["cells"] for r in mine], [r["markers"] for r in mine]
    if not (_near(cells, measured_cells) and _near(markers, measured_markers)):
        raise LookupError(
            f"no measured {problem} runs on {device} near {cells:.3g} cells and {markers:.3g} markers (measured: "
            f"{_span(measured_cells)} cells, {_span(measured_markers)} markers)"
        )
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
    problem = problem_of(scene)
    try:
        if problem is None:
            raise LookupError("no measured reference problem matches this scene")
        (a, b), fitted = cost_model(runs, device, problem, scene.domain.volume, markers)
        ms = a * scene.domain.volume + b * markers
        time = (
            f"expected run time ≈ {_duration(1e-3 * ms * scene.steps)} on {device} ({scene.steps} steps at ≈ {ms:.3g} ms "
            f"a step, fitted to {len(fitted)} measured {problem} runs there)"
        )
    except LookupError as why:
        time = f"expected run time: {why}"
    return [error, time]


def _span(values) -> str:
    low, high = min(values), max(values)
    return f"{low:.3g}" if low == high else f"{low:.3g}-{high:.3g}"


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.2g} s"
    if seconds < 7200:
        return f"{seconds / 60:.2g} min"
    return f"{seconds / 3600:.3g} h"
