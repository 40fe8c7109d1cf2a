"""Where a scene lies on the measured stability map (warpfib/data/stability_map.json, written by
`nice -n 19 python tools/stability_map.py`): the limits it crosses, refused by warpfib.preflight,
and those it comes near, warned by warpfib.scene.checks; each names the knob and what moves it.

The map holds points, each stable over its horizon or diverged at a step. Limits read from it,
each an edge between the last stable and the first diverged point of a series:
  tau window    free rigid particles spin up below a low and above a high tau (the explicit
                fluid–body coupling); per shape, its gamma dependence at d = 6 and its d
                dependence at gamma = 1.25, combined as separable factors and interpolated
                linearly in log gamma and log d (the low edge in tau - 1/2, the high edge in
                1/(tau - 1/2), where 0 means no edge was found); fp16 and BGK scale both edges
                by their ratio to TRT/fp32 at the base point;
  speed         the settling-speed estimate (Scene.speeds) against the speeds of the last stable
                and first diverged Ar at each tau, interpolated in log nu;
  sigma         flexible cylinders softer than the first diverged sigma, interpolated in log d;
  solids        suspensions denser than the first diverged solids fraction.
A scene beyond the diverged side of an edge is refused; one within NEAR of the stable side
warned. Outside the measured ranges of gamma, d or nu, a limit is read at the nearest measured
value and only warns: the map does not show those scenes diverging.
"""

import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warpfib import units

MAP_PATH = Path(__file__).resolve().parent / "data" / "stability_map.json"
NEAR = 1.25  # a scene within this factor of a limit's stable side (in its own measure) is warned
BASE = {"shape": "cylinder", "d": 6, "gamma": 1.25, "ar": 4.15, "tau": 0.75, "storage": "fp32", "collision": "trt"}


def coordinates(scene) -> dict:
    """The quantities the map is read in: shape, d, gamma, tau and viscosity, storage and collision,
    the fastest lattice speed the scene drives (Scene.speeds) and its Mach number, the
    flexibility sigma of the scene (None: rigid, or no gravity) and the solids fraction."""
    p, fluid = scene.particles, scene.fluid
    speeds = scene.speeds()
    out = {
        "tau": fluid.tau,
        "viscosity": fluid.viscosity,
        "storage": fluid.storage,
        "collision": fluid.collision,
        "speed": max(speeds.values(), default=0.0),
        "mach": scene.mach(),
    }
    if p is None:
        return out
    return out | {
        "shape": p.shape,
        "d": p.diameter,
        "gamma": p.gamma,
        "free": p.motion == "free",
        "count": p.count,
        "sigma": p.sigma,
        "solids_fraction": units.solids_fraction(p.count, p.volume, scene.domain.volume),
    }


@dataclass(frozen=True)
class Edge:
    """Between the last stable and the first diverged value of a knob; `inside`: whether the
    scene lies within the measured ranges the edge was read from."""

    stable: float
    diverged: float
    inside: bool = True


@dataclass(frozen=True)
class Finding:
    """A limit the scene crosses (diverges: True) or comes near; message: one sentence."""

    diverges: bool
    message: str


@functools.cache
def load_map(path=MAP_PATH) -> dict:
    return json.loads(Path(path).read_text()) if Path(path).is_file() else {"points": [], "horizon": 0}


def _where(points, **fixed) -> list:
    return [p for p in points if all(p[k] == v for k, v in fixed.items())]


def edges(points, knob: str) -> list:
    """(stable, diverged) neighbours along `knob` where the outcome changes, in order."""
    ordered = sorted(points, key=lambda p: p[knob])
    return [
        (a, b) if a["outcome"] == "stable" else (b, a)
        for a, b in zip(ordered, ordered[1:])
        if a["outcome"] != b["outcome"]
    ]


def _tau_edges(points) -> tuple:
    """Low and high edges of a tau series, as Edge in tau - 1/2 (low) and 1/(tau - 1/2) (high),
    around the run of stable points nearest the base tau (a stable point beyond a diverged one,
    as fp16 at tau = 0.505, whose populations stall, does not widen the window); 0 for an edge
    the series does not reach. None if no point of the series is stable."""
    ordered = sorted(points, key=lambda p: p["tau"])
    stable = [i for i, p in enumerate(ordered) if p["outcome"] == "stable"]
    if not stable:
        return None
    first = last = min(stable, key=lambda i: abs(math.log((ordered[i]["tau"] - 0.5) / (BASE["tau"] - 0.5))))
    while first > 0 and ordered[first - 1]["outcome"] == "stable":
        first -= 1
    while last < len(ordered) - 1 and ordered[last + 1]["outcome"] == "stable":
        last += 1
    nu = [p["tau"] - 0.5 for p in ordered]
    low = Edge(nu[first], nu[first - 1] if first > 0 else 0.0)
    high = Edge(1.0 / nu[last], 1.0 / nu[last + 1] if last < len(ordered) - 1 else 0.0)
    return low, high


def _interpolate(x: float, table: dict) -> tuple:
    """Linear interpolation of {x: (stable, diverged)} in log x; (values, inside the range)."""
    xs = sorted(table)
    inside = xs[0] <= x <= xs[-1]
    x = min(max(x, xs[0]), xs[-1])
    logs = np.log(xs)
    return tuple(float(np.interp(math.log(x), logs, [table[k][i] for k in xs])) for i in (0, 1)), inside


def tau_window(shape: str, gamma: float, d: float, storage: str, collision: str, points=None) -> tuple | None:
    """(low, high) Edge of the tau window for free rigid particles, or None where the map holds
    no tau series of that shape."""
    points = load_map()["points"] if points is None else points
    single = [p for p in points if p["sigma"] is None and p["pitch"] is None and p["ar"] == BASE["ar"]]

    def series(**fixed):
        return _tau_edges(_where(single, shape=shape, **({"storage": "fp32", "collision": "trt"} | fixed)))

    by_gamma = {g: series(d=BASE["d"], gamma=g) for g in {p["gamma"] for p in _where(single, shape=shape, d=BASE["d"])}}
    by_d = {
        m: series(d=m, gamma=BASE["gamma"]) for m in {p["d"] for p in _where(single, shape=shape, gamma=BASE["gamma"])}
    }
    base = by_gamma.get(BASE["gamma"])
    if base is None:
        return None
    window = []
    for side in (0, 1):
        at_gamma, gamma_inside = _interpolate(gamma, {g: _pair(e[side]) for g, e in by_gamma.items() if e})
        ratios = {m: _ratio(e[side], base[side]) for m, e in by_d.items() if e}
        at_d, d_inside = _interpolate(d, ratios)
        scale = np.ones(2)
        for knob, value in (("storage", storage), ("collision", collision)):
            variant = series(d=BASE["d"], gamma=BASE["gamma"], **{knob: value})
            if value != BASE[knob] and variant is not None:
                scale *= _ratio(variant[side], base[side])
        stable, diverged = np.array(at_gamma) * at_d * scale
        window.append(Edge(float(stable), float(diverged), gamma_inside and d_inside))
    return tuple(window)


def _pair(edge: Edge) -> tuple:
    return edge.stable, edge.diverged


def _ratio(edge: Edge, base: Edge) -> tuple:
    """An edge relative to the base series' edge (1 where the base has none)."""
    return (edge.stable / base.stable if base.stable else 1.0), (
        edge.diverged / base.diverged if base.diverged else 1.0
    )


def speed_limit(nu: float, storage: str, collision: str, points=None) -> Edge | None:
    """Stokes-bound settling speeds of the last stable and first diverged Ar at viscosity nu, from
    the Ar series of that storage and collision (else of TRT/fp32), as an Edge in 1/speed (the
    map's settling points drive nothing else, so their fastest speed is that bound)."""
    points = load_map()["points"] if points is None else points
    rigid = [p for p in points if p["sigma"] is None and p["pitch"] is None]
    fixed = {k: v for k, v in BASE.items() if k not in ("ar", "tau", "storage", "collision")}
    for variant in ({"storage": storage, "collision": collision}, {"storage": "fp32", "collision": "trt"}):
        series = _where(rigid, **fixed, **variant)
        table = {}
        for tau in {p["tau"] for p in series}:
            found = edges(_where(series, tau=tau), "ar")
            if len(found) == 1:  # stable below one edge along Ar: tau inside the window
                stable, diverged = found[0]
                table[units.viscosity(tau)] = (-math.log(stable["speed"]), -math.log(diverged["speed"]))
        if table:
            (stable, diverged), inside = _interpolate(nu, table)
            return Edge(math.exp(stable), math.exp(diverged), inside)
    return None


def sigma_limit(d: float, points=None) -> Edge | None:
    """sigma of the last stable and first diverged flexible cylinder, interpolated in log d."""
    points = load_map()["points"] if points is None else points
    table = {}
    for m in {p["d"] for p in points if p["sigma"] is not None}:
        found = edges([p for p in points if p["sigma"] is not None and p["d"] == m], "sigma")
        if found:
            stable, diverged = found[-1]  # the stiffest change: stable above it
            table[m] = (math.log(stable["sigma"]), math.log(diverged["sigma"]))
    if not table:
        return None
    (stable, diverged), inside = _interpolate(d, table)
    return Edge(math.exp(stable), math.exp(diverged), inside)


def solids_limit(points=None) -> Edge | None:
    """Solids fractions of the last stable and first diverged array, as an Edge in 1/fraction."""
    points = load_map()["points"] if points is None else points
    found = edges([p for p in points if p["pitch"] is not None], "solids_fraction")
    if not found:
        return None
    stable, diverged = found[0]  # the loosest change: stable below it
    return Edge(1.0 / stable["solids_fraction"], 1.0 / diverged["solids_fraction"])


def assess(scene) -> list:
    """The limits of the map that a scene of free particles crosses or comes near, as Findings."""
    c = coordinates(scene)
    if scene.particles is None or not c["free"]:
        return []
    horizon = load_map()["horizon"]
    variant = f"({c['collision'].upper()}, {c['storage']})"
    whom = f"free {c['shape']}s of particles.gamma = {c['gamma']:g}, d = {c['d']:g} cells {variant}"
    tau = f"fluid.tau = {c['tau']:g}"
    found = []
    window = tau_window(c["shape"], c["gamma"], c["d"], c["storage"], c["collision"])
    if window is not None:
        low, high = window
        spin = "raise fluid.tau, particles.diameter or particles.gamma"
        found += _against(c["tau"] - 0.5, low, "tau", lambda v: f"{0.5 + v:.4g}", tau, whom, spin, horizon)
        found += _against(
            1.0 / (c["tau"] - 0.5),
            high,
            "tau",
            lambda v: f"{0.5 + 1.0 / v:.4g}",
            tau,
            whom,
            "lower fluid.tau, or raise particles.diameter or particles.gamma",
            horizon,
            lower=False,
        )
    settling = scene.settling_velocity()
    limit = speed_limit(c["viscosity"], c["storage"], c["collision"]) if settling else None
    if limit is not None:
        found += _against(
            1.0 / settling,
            limit,
            "the settling speed",
            lambda v: f"{1.0 / v:.3g}",
            f"the settling speed estimate {settling:.3g} (Stokes bound)",
            f"settling particles at {tau} {variant}",
            "slow it down: a smaller groups.Ar (gravity), a larger particles.diameter or a smaller fluid.tau",
            horizon,
            lower=False,
        )
    limit = sigma_limit(c["d"]) if c["sigma"] is not None else None
    if limit is not None:
        found += _against(
            c["sigma"],
            limit,
            "sigma",
            lambda v: f"{v:.3g}",
            f"groups.sigma = {c['sigma']:.3g}",
            f"flexible cylinders of d = {c['d']:g} cells",
            "stiffen them: a larger groups.sigma",
            horizon,
        )
    limit = solids_limit() if c["count"] > 1 else None
    if limit is not None:
        found += _against(
            1.0 / c["solids_fraction"],
            limit,
            "the solids fraction",
            lambda v: f"{1.0 / v:.3g}",
            f"the solids fraction {c['solids_fraction']:.3g}",
            "settling suspensions",
            "fewer particles or a larger domain",
            horizon,
            lower=False,
        )
    return found


def _against(value, edge: Edge, name, show, subject, whom, fix, horizon, lower=True) -> list:
    """A Finding for `value`, a measure of the scene that falls toward the limit: at or past the
    edge's diverged side refused (where the edge was read inside the measured ranges), within
    NEAR of its stable side warned. `show` writes a measure in the knob's own terms."""
    kind, relation = ("lower", "<=") if lower else ("upper", ">=")
    diverged = f"{name} {relation} {show(edge.diverged)}" if edge.diverged else "none measured"
    if edge.diverged and value <= edge.diverged and edge.inside:
        return [
            Finding(
                True,
                (
                    f"{subject} is not allowed for {whom}: in the stability map they diverged at {diverged} within {horizon} "
                    f"steps and ran at {show(edge.stable)} (tools/stability_map.py); {fix}"
                ),
            )
        ]
    if value < NEAR * edge.stable:
        beyond = "" if edge.inside else ", read at the nearest measured gamma, d or tau (the map does not reach here)"
        return [
            Finding(
                False,
                (
                    f"{subject} is near the stability map's {kind} limit of {name} for {whom}: they ran at {show(edge.stable)} "
                    f"over {horizon} steps and diverged at {diverged}{beyond}; a longer run may diverge; {fix}"
                ),
            )
        ]
    return []
