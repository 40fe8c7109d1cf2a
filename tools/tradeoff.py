"""Speed against accuracy: reference problems over the knobs, each run's error against its
reference and its cost (device, ms per step, steps, wall time to the answer, device memory).

    python tools/tradeoff.py [--problems sphere settling fiber] [--d 6 8 12 16] [--finest 24]
                             [--presets draft standard paper] [--vary tau iterations spacing
                             storage segments] [--vary-at D] [--box small|paper] [--max-steps N]
                             [--budget SECONDS] [--device cpu] [--out runs/tradeoff]
    python tools/tradeoff.py --merge RECORD.json [...] [--figure PNG]   # into warpfib/data/tradeoff.json
    python tools/tradeoff.py --rescore RECORD.json       # references and errors again, no runs

Problems (PROBLEMS):
  sphere    a fixed sphere in a periodic cube (side 8d/3) with the flow held at Re = U d / nu =
            0.1: the drag (the holding body force times the volume) against Sangani & Acrivos
            (1982) at the sphere's volume fraction; run until the drag changes by less than
            1e-4 over a chunk of steps.
  settling  the flexible cylinder of scenes/settling.toml (paper §5.1, sigma = 5): plateau Re_s
            and dw/d (median over t nu/d^2 from 4 to 6, tools/settling_study.py) against a
            Richardson extrapolation (`richardson`) from the two finest standard runs; --box
            small runs it in a 6d x 3d x 7d box instead of the paper's 8d x 8d x 12d.
  fiber     the clamped fiber of scenes/microchannel.toml (§5.2) at chi = 1e-4 and 1e-3: the
            tip deflection at chi = 1e-3 against a Richardson extrapolation from the two finest
            standard runs; beside it the tip against the exact cantilever under the run's own
            loads (tools/microchannel_study.py: the beam's share of the error) and the slope
            of log(w/l) against log(chi) (Fig. 7; 1 in the linear regime).
  tank      the single-phase tank of scenes/tank_single.toml scaled to D = 14.17 d (the paper's
            D at d = 12): the power number against the finest standard run (`Tank`); its own
            knob is the steps per impeller revolution (`revolution`, times the paper's).

Runs, most needed first (past --budget seconds a problem starts no new run): the standard preset at
every --d and --finest, the other presets (draft, paper) at every --d; at --vary-at (the
smallest d by default), each knob of --vary that the problem has (KNOBS) changed alone from the
standard preset (VARIES).
A scene the readers refuse (e.g. 30 segments of fewer than 2 cells) is recorded as refused.
Timing starts after the first step (kernel compilation left out) and stops at the answer.

Writes tradeoff.json (the record; --merge adds its runs to the table warpfib.prediction reads,
replacing runs of the same device, problem, box, d and knobs), tradeoff.png (error against wall
time, a curve of the fastest-for-its-error runs per problem) and prints a table.
"""

import argparse
import gc
import json
import math
import sys
import time
import tomllib
from pathlib import Path

import h5py
import numpy as np
import warp as wp

from warpfib import prediction, preflight, units
from warpfib.io.hdf5 import SeriesFile
from warpfib.scene import MIN_SEGMENT_LENGTH, Scene, SceneError
from warpfib.scene.quality import PRESETS
from warpfib.simulation import Simulation

SCENES = Path(__file__).resolve().parents[1] / "scenes"
sys.path.insert(0, str(Path(__file__).resolve().parent))
import microchannel_study  # noqa: E402
import settling_study  # noqa: E402

STANDARD = "standard"
VARIES = {  # knob: the values tried alone at --vary-at, from the standard preset
    "tau": [0.6, 1.0],
    "iterations": [2, 3],
    "spacing": [0.35, 0.7],
    "storage": ["fp16"],
    "segments": [10, 30],
    "revolution": [0.5, 2.0],  # steps per impeller revolution, times the paper's (tank only)
}
KEYS = {  # knob: (section, key) in the scene
    "tau": ("fluid", "tau"),
    "iterations": ("forcing", "iterations"),
    "spacing": ("forcing", "marker_spacing"),
    "storage": ("fluid", "storage"),
    "segments": ("particles", "segments"),
}  # revolution: the tank sets steps_per_revolution itself
PRESET_KEYS = ("iterations", "spacing", "storage", "segments")  # what a preset sets


def edit(text: str, section: str, key: str, value=None) -> str:
    """The TOML text with section.key set to `value` (a Python value) or removed (None)."""
    lines = text.splitlines()
    header = f"[{section}]"
    start = next((i for i, line in enumerate(lines) if line.split("#")[0].strip() == header), None)
    if start is None:
        return text if value is None else text.rstrip("\n") + f"\n{header}\n{key} = {json.dumps(value)}\n"
    end = next((i for i in range(start + 1, len(lines)) if lines[i].lstrip().startswith("[")), len(lines))
    for i in range(start + 1, end):
        if lines[i].split("=")[0].strip() == key:
            if value is None:
                del lines[i]
            else:
                lines[i] = f"{key} = {json.dumps(value)}"
            return "\n".join(lines) + "\n"
    if value is not None:
        lines.insert(start + 1, f"{key} = {json.dumps(value)}")
    return "\n".join(lines) + "\n"


def with_knobs(text: str, preset: str, knobs: dict) -> str:
    """A scene text on a [quality] preset: the keys the preset sets are removed so that it applies,
    then the explicit knobs are set."""
    for knob in PRESET_KEYS:
        text = edit(text, *KEYS[knob])
    text = edit(text, "quality", "preset", preset)
    for knob, value in knobs.items():
        text = edit(text, *KEYS[knob], value)
    return text


def drive(scene: Scene, device, path: Path, converged=None) -> dict:
    """Run `scene` to run.steps (or until converged(sim) after an output), writing its series to
    `path`; the cost of the steps after the first."""
    gc.collect()  # the last run's arrays go back to the pool before this run's are counted
    before = _used_memory(wp.get_device(device))
    sim = Simulation(scene, device)
    path.parent.mkdir(parents=True, exist_ok=True)
    first = sim.observables()
    series = SeriesFile(path, scene.text, scene.derived(), first, scene.units)
    series.append(first)
    sim.advance(1)  # compiles the kernels, outside the timing
    wp.synchronize_device(sim.device)
    start, first = time.perf_counter(), sim.steps
    while sim.steps < scene.steps:
        sim.advance(min(scene.output.interval - sim.steps % scene.output.interval, scene.steps - sim.steps))
        sim.check_diverged()
        series.append(sim.observables())
        if converged is not None and converged(sim):
            break
    wp.synchronize_device(sim.device)
    wall = time.perf_counter() - start
    device = sim.device
    return {
        "device": device.name,
        "steps": sim.steps,
        "cells": scene.domain.volume,
        "markers": sim.markers.n_markers if scene.particles is not None else 0,
        "ms_per_step": 1e3 * wall / (sim.steps - first),
        "wall_s": wall * sim.steps / (sim.steps - first),
        "memory_bytes": _used_memory(device) - before if device.is_cuda else None,
        "memory_estimate_bytes": sum(preflight.memory_estimate(scene).values()),
        "sim": sim,
    }


def _used_memory(device) -> int:
    return wp.get_mempool_used_mem_current(device) if device.is_cuda else 0


def sangani_acrivos(c: float) -> float:
    """K(c) of a simple cubic array of spheres at volume fraction c: F = 6 pi mu a U K."""
    return 1.0 / (1 - 1.7601 * c ** (1 / 3) + c - 1.5593 * c**2 + 3.9799 * c ** (8 / 3) - 3.0734 * c ** (10 / 3))


class Sphere:
    name, quantity = "sphere", "drag"
    KNOBS = ("tau", "iterations", "spacing", "storage")
    REYNOLDS = 0.1
    TOLERANCE = 1e-4  # relative change of the drag over a chunk of outputs that counts as steady

    def scene(self, d: int, preset: str, knobs: dict, args) -> Scene:
        n = round(8 * d / 3)
        tau = knobs.get("tau", 0.75)
        text = f"""
[domain]
size = [{n}, {n}, {n}]
faces = {{ x = "periodic", y = "periodic", z = "periodic" }}
[fluid]
tau = {tau}
[flow]
superficial_velocity = {self.REYNOLDS * units.viscosity(tau) / d:.6e}
axis = "x"
[particles]
shape = "sphere"
diameter = {d}
motion = "fixed"
[[particles.list]]
position = [{n / 2}, {n / 2}, {n / 2}]
[contacts]
enabled = false
[output]
interval = {max(10, 10 * round(n * n / units.viscosity(tau) / 500))}
[run]
steps = {args.max_steps or 2_000_000}
"""
        return Scene.from_text(with_knobs(text, preset, {k: v for k, v in knobs.items() if k != "tau"}), f"sphere_d{d}")

    def run(self, scene: Scene, args, path: Path) -> dict:
        drags = []

        def converged(sim):
            drags.append(sim.flow.force * sim.fluid.cells)
            return len(drags) > 2 and abs(drags[-1] - drags[-2]) < self.TOLERANCE * abs(drags[-1])

        cost = drive(scene, args.device, path, converged)
        sim, p = cost.pop("sim"), scene.particles
        c = p.volume / scene.domain.volume
        nu, u = scene.fluid.viscosity, scene.flow.superficial_velocity
        ratio = drags[-1] / (6 * math.pi * nu * 0.5 * p.diameter * u * sangani_acrivos(c))
        return cost | {"value": ratio, "error": ratio - 1.0, "converged": len(drags) > 2 and sim.steps < scene.steps}

    def references(self, runs: list) -> dict:
        return {"drag": "Sangani & Acrivos (1982), analytic: error = drag / (6 pi mu a U K(c)) - 1"}


class Settling:
    name, quantity = "settling", "Re_s"
    KNOBS = ("tau", "iterations", "spacing", "storage", "segments")
    PLATEAU_TO = 6.0  # viscous times d^2/nu a run lasts; the plateau starts at settling_study.PLATEAU_FROM
    OUTPUTS = 60

    def scene(self, d: int, preset: str, knobs: dict, args) -> Scene:
        most = int(4 * d // MIN_SEGMENT_LENGTH)  # the segments of l = 4d; the preset or knob sets them below
        text = settling_study.scene_for(d, 5.0, min(20, most), 1.0).text
        tau = knobs.get("tau", 0.75)
        steps = round(self.PLATEAU_TO * d * d / units.viscosity(tau))
        if args.max_steps:
            steps = min(steps, args.max_steps)
        if args.box == "small":
            for old, new in (
                ("size_d = [8, 8, 12]", "size_d = [6, 3, 7]"),
                (f"position = [{4.0 * d}, {4.0 * d}, {10.5 * d}]", f"position = [{3.0 * d}, {1.5 * d}, {5.5 * d}]"),
            ):
                if old not in text:
                    raise RuntimeError(f"settling.toml no longer holds {old!r}; update this tool")
                text = text.replace(old, new)
        text = edit(text, "run", "steps", steps)
        text = edit(text, "output", "interval", max(1, steps // self.OUTPUTS))
        knobs = knobs | {"tau": tau}
        return Scene.from_text(with_knobs(text, preset, knobs), f"settling_d{d}")

    def run(self, scene: Scene, args, path: Path) -> dict:
        cost = drive(scene, args.device, path)
        cost.pop("sim")
        found = settling_study.plateau(path, scene.particles.diameter)
        return cost | {"value": found["re_plateau"], "dw": found["dw_plateau"]}

    def references(self, runs: list) -> dict:
        return {
            box: richardson([r for r in runs if r["box"] == box], ("value", "dw")) for box in {r["box"] for r in runs}
        }


class Fiber:
    name, quantity = "fiber", "tip deflection"
    KNOBS = ("tau", "iterations", "spacing", "storage", "segments")
    CHI = (1e-4, 1e-3)

    def scene(self, d: int, preset: str, knobs: dict, args) -> Scene:
        """The channel at chi = CHI[-1]; run() makes the others from it."""
        tau = knobs.get("tau", 0.75)
        text = microchannel_study.scene_for(d, self.CHI[-1], 2.0, 1.0).text
        text = edit(text, "fluid", "tau", tau)
        base = Scene.from_text(text)  # the flow is held at Re_W = 0.1 for the scene's tau
        velocity = microchannel_study.REYNOLDS_W * base.fluid.viscosity / base.channel_depth()
        steps = round(microchannel_study.VISCOUS_TIMES * base.channel_depth() ** 2 / base.fluid.viscosity)
        if args.max_steps:
            steps = min(steps, args.max_steps)
        text = edit(text, "flow", "superficial_velocity", float(f"{velocity:.6e}"))
        text = edit(text, "run", "steps", steps)
        text = edit(text, "output", "interval", max(1, steps // microchannel_study.OUTPUTS))
        return Scene.from_text(with_knobs(text, preset, knobs), f"fiber_d{d}")

    def run(self, scene: Scene, args, path: Path) -> dict:
        """Both chi; the cost is that of the pair (the slope needs both)."""
        found, total = [], None
        for chi in self.CHI:
            text = scene.text.replace(f"chi = {self.CHI[-1]:g}", f"chi = {chi:g}")
            each = Scene.from_text(text, f"{scene.name}_chi{chi:g}")
            cost = drive(each, args.device, path.with_name(f"{path.stem}_chi{chi:g}.h5"))
            cost.pop("sim")
            found.append(microchannel_study.steady(path.with_name(f"{path.stem}_chi{chi:g}.h5"), each))
            total = cost if total is None else total | {k: total[k] + cost[k] for k in ("steps", "wall_s")}
        slope = math.log(found[1]["tip"] / found[0]["tip"]) / math.log(self.CHI[1] / self.CHI[0])
        return total | {
            "value": found[-1]["tip"],
            "beam_error": found[-1]["cantilever_vs_run"],
            "slope": slope,
            "slope_error": slope - 1.0,
            "tip_drift": found[-1]["tip_drift"],
        }

    def references(self, runs: list) -> dict:
        return richardson(runs, ("value",)) | {
            "beam": "exact Euler-Bernoulli cantilever under the run's own loads",
            "slope": 1.0,
        }


class Tank:
    """scenes/tank_single.toml (D = 170.07 cells at the paper's d = 12) with every length scaled
    to D = d x prediction.TANK_D_PER_D, the hub, shaft and blades kept at least as thick as the impeller
    reader allows, T steps a revolution (4000 d / 12: the paper's tip speed, times the knob
    `revolution`) and nu = N D^2 / Re at its Re = 87; Po averaged over the second half of
    REVOLUTIONS revolutions."""

    name, quantity = "tank", "Po"
    KNOBS = ("iterations", "spacing", "storage", "revolution")  # tau follows from Re and the revolution
    REVOLUTIONS = 10
    LENGTHS = (
        "diameter",
        "clearance",
        "blade_width",
        "blade_thickness",
        "hub_diameter",
        "hub_height",
        "shaft_diameter",
    )
    THINNEST = {
        "blade_width": 2.0,
        "blade_thickness": 2.0,
        "hub_diameter": 3.0,
        "hub_height": 3.0,
        "shaft_diameter": 3.0,
    }
    REYNOLDS = 87.0

    def scene(self, d: int, preset: str, knobs: dict, args) -> Scene:
        base = Scene.load(SCENES / "tank_single.toml")
        scale = d * prediction.TANK_D_PER_D / base.impeller.diameter
        steps = round(base.impeller.steps_per_revolution * scale * knobs.get("revolution", 1.0))
        diameter = base.impeller.diameter * scale
        nu = diameter**2 / (steps * self.REYNOLDS)
        text = edit(base.text, "domain", "size", [max(8, round(n * scale)) for n in base.domain.shape])
        impeller = tomllib.loads(base.text)["impeller"]
        for key in self.LENGTHS:
            text = edit(text, "impeller", key, round(max(self.THINNEST.get(key, 0.0), impeller[key] * scale), 3))
        text = edit(text, "impeller", "steps_per_revolution", steps)
        text = edit(text, "impeller", "ramp_steps", steps)
        text = edit(text, "fluid", "tau", round(units.tau_for_viscosity(nu), 6))
        text = edit(text, "output", "interval", steps)
        text = edit(text, "run", "steps", min(self.REVOLUTIONS * steps, args.max_steps or self.REVOLUTIONS * steps))
        return Scene.from_text(
            with_knobs(text, preset, {k: v for k, v in knobs.items() if k != "revolution"}), f"tank_d{d}"
        )

    def run(self, scene: Scene, args, path: Path) -> dict:
        cost = drive(scene, args.device, path)
        cost.pop("sim")
        with h5py.File(path) as f:
            po, turns = f["series/power_number"][:], f["series/impeller_revolutions"][:]
        late = turns > 0.5 * turns[-1]
        return cost | {"value": float(np.mean(po[late])), "steps_per_revolution": scene.impeller.steps_per_revolution}

    def references(self, runs: list) -> dict:
        """Po of the finest standard run; every other run gets its error against it (that one is
        the reference, without an error of its own)."""
        base = [r for r in runs if _is_base(r) and "value" in r]
        if not base:
            return {}
        finest = max(base, key=lambda r: r["d"])
        for r in runs:
            if "value" in r and r is not finest:
                r["error"] = r["value"] / finest["value"] - 1.0
        finest.pop("error", None)
        return {"Po": finest["value"], "from_d": finest["d"]}


def richardson(runs: list, quantities: tuple) -> dict:
    """Richardson extrapolation of each quantity from the finest standard-preset runs: its order
    from the three finest where they converge monotonically at an order from MIN_ORDER to
    MAX_ORDER (`order_from`), else 1 (the trilinear immersed boundary's formal order), and the
    limit from the two finest. Each run gets its relative error against it (`error` for "value",
    else `<quantity>_error`). Empty with fewer than two such runs."""
    base = sorted((r for r in runs if _is_base(r) and "value" in r), key=lambda r: r["d"])
    if len(base) < 2:
        return {}
    coarse, fine = base[-2:]
    out = {"from_d": [coarse["d"], fine["d"]], "limit": {}, "order": {}}
    for q in quantities:
        order = order_from([(r["d"], r[q]) for r in base[-3:]]) if len(base) > 2 else None
        p = 1.0 if order is None else order
        limit = fine[q] + (fine[q] - coarse[q]) / ((fine["d"] / coarse["d"]) ** p - 1.0)
        out["limit"][q], out["order"][q] = limit, (p if order is not None else "1 (assumed)")
        for r in runs:
            if "value" in r:
                r["error" if q == "value" else f"{q}_error"] = r[q] / limit - 1.0
    return out


MIN_ORDER, MAX_ORDER = 0.5, 3.0


def order_from(points: list) -> float | None:
    """The order p of v(d) = v_inf + C d^-p through three (d, v), by bisection, or None where the
    differences change sign or need p outside MIN_ORDER..MAX_ORDER."""
    (d1, v1), (d2, v2), (d3, v3) = points
    if (v2 - v1) * (v3 - v2) <= 0.0:
        return None
    target = (v2 - v1) / (v3 - v2)

    def ratio(p):  # grows with p
        return (d1**-p - d2**-p) / (d2**-p - d3**-p)

    low, high = MIN_ORDER, MAX_ORDER
    if not ratio(low) <= target <= ratio(high):
        return None
    for _ in range(60):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if ratio(middle) < target else (low, middle)
    return 0.5 * (low + high)


PROBLEMS = {p.name: p for p in (Sphere(), Settling(), Fiber(), Tank())}


def _is_base(run: dict) -> bool:
    return run["preset"] == STANDARD and not run["knobs"]


def plan(d_values: list, finest: list, presets: list, vary: list, vary_at: int) -> list:
    """(d, preset, knobs), most needed first: the standard preset at every d and the finest, the
    other presets at every d, then one knob at a time at vary_at."""
    runs = [(d, STANDARD, {}) for d in sorted({*d_values, *finest}) if STANDARD in presets]
    runs += [(d, preset, {}) for d in d_values for preset in presets if preset != STANDARD]
    return runs + [(vary_at, STANDARD, {knob: value}) for knob in vary for value in VARIES[knob]]


def label(run: dict) -> str:
    knobs = ", ".join(f"{k}={v}" for k, v in run["knobs"].items())
    return f"{run['problem']} d={run['d']} {run['preset']}" + (f" {knobs}" if knobs else "")


def report(runs: list):
    print(f"{'run':40s} {'value':>9s} {'error':>8s} {'steps':>8s} {'ms/step':>8s} {'wall s':>8s} {'memory':>9s}")
    for r in runs:
        if "value" not in r:
            print(f"{label(r):40s} {r.get('refused') or r.get('failed')}")
            continue
        error = f"{100 * r['error']:+7.2f}%" if "error" in r else "    -   "
        print(
            f"{label(r):40s} {r['value']:9.4g} {error} {r['steps']:8d} {r['ms_per_step']:8.3f} {r['wall_s']:8.1f} "
            f"{preflight.size(r['memory_bytes'] or r['memory_estimate_bytes']):>9s}"
        )


def pareto_figure(runs: list, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for problem in PROBLEMS.values():
        done = sorted((r for r in runs if r["problem"] == problem.name and "error" in r), key=lambda r: r["wall_s"])
        if not done:
            continue
        wall, error = np.array([r["wall_s"] for r in done]), np.array([max(abs(r["error"]), 1e-5) for r in done])
        (dots,) = ax.loglog(wall, 100 * error, "o", ms=4, alpha=0.6)
        front = np.minimum.accumulate(error)
        keep = np.r_[True, front[1:] < front[:-1]]
        ax.loglog(
            wall[keep], 100 * front[keep], "-", color=dots.get_color(), label=f"{problem.name} ({problem.quantity})"
        )
    ax.set_xlabel("wall time to the answer [s]")
    ax.set_ylabel("|error| [%]")
    ax.set_title(f"speed against accuracy on {runs[0]['device'] if runs else '?'}", fontsize="small")
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def score(runs: list) -> dict:
    """The references of each device's runs of each problem; sets every run's errors."""
    groups = {(r["device"], r["problem"]) for r in runs}
    return {
        f"{problem} on {device}": PROBLEMS[problem].references(
            [r for r in runs if (r["device"], r["problem"]) == (device, problem)]
        )
        for device, problem in sorted(groups)
    }


def rescore(path: Path):
    """Recompute the references and errors of a record from its runs' values (after a change of
    how a problem scores, without running again)."""
    record = json.loads(path.read_text())
    record["references"] = score(record["runs"])
    path.write_text(json.dumps(record, indent=1) + "\n")
    report(record["runs"])


def run_key(run: dict) -> tuple:
    """What makes two measured runs the same run (a newer one replaces an older one)."""
    return (
        run["device"],
        run["problem"],
        run["box"],
        run["d"],
        run["preset"],
        json.dumps(run["knobs"], sort_keys=True),
    )


def merge(records: list, table: Path, figure: Path | None):
    """Add the records' measured runs to the table, replacing runs with the same key, and score
    the table anew (a reference comes from all of a device's runs of a problem); `figure`: the
    Pareto plot of the table's runs on the records' devices."""
    known = json.loads(table.read_text()) if table.is_file() else {"runs": []}
    runs = {run_key(r): r for r in known["runs"]}
    for record in records:
        runs |= {run_key(r): r for r in json.loads(Path(record).read_text())["runs"] if "value" in r}
    known["runs"] = sorted(runs.values(), key=lambda r: (r["device"], r["problem"], r["box"] or "", r["d"], label(r)))
    known["references"] = score(known["runs"])
    table.write_text(json.dumps(known, indent=1) + "\n")
    print(f"{table}: {len(known['runs'])} runs")
    if figure is not None:
        devices = {r["device"] for record in records for r in json.loads(Path(record).read_text())["runs"]}
        pareto_figure([r for r in known["runs"] if r["device"] in devices], figure)
        print(f"wrote {figure}")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problems", nargs="+", choices=list(PROBLEMS), default=list(PROBLEMS))
    parser.add_argument("--d", type=int, nargs="+", default=[6, 8, 12, 16], help="diameters in cells of every preset")
    parser.add_argument("--finest", type=int, nargs="*", default=[24], help="diameters of the standard preset only")
    parser.add_argument("--presets", nargs="+", choices=list(PRESETS), default=list(PRESETS))
    parser.add_argument("--vary", nargs="*", choices=list(VARIES), default=list(VARIES))
    parser.add_argument("--vary-at", type=int, default=None, help="d of the one-knob runs [the smallest --d]")
    parser.add_argument("--box", choices=("small", "paper"), default="paper", help="settling box")
    parser.add_argument("--max-steps", type=int, default=None, help="cap on the steps of every run (quick checks)")
    parser.add_argument(
        "--budget", type=float, default=None, help="seconds a problem may take before no new run of it starts"
    )
    parser.add_argument("--device", default=None)
    parser.add_argument("--out", default="runs/tradeoff")
    parser.add_argument("--merge", nargs="+", default=None, help="records to add to the table, then exit")
    parser.add_argument("--rescore", default=None, help="a record whose references and errors to recompute, then exit")
    parser.add_argument("--table", default=str(prediction.TABLE_PATH))
    parser.add_argument(
        "--figure", default=None, help="with --merge: where to draw the Pareto plot of the merged device(s)"
    )
    args = parser.parse_args()
    if args.merge:
        merge(args.merge, Path(args.table), args.figure and Path(args.figure))
        return
    if args.rescore:
        rescore(Path(args.rescore))
        return
    wp.config.quiet = True
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs, references = [], {}
    command = "python tools/tradeoff.py " + " ".join(sys.argv[1:])

    def save():
        record = {
            "command": command,
            "device": runs[0]["device"] if runs else None,
            "references": references,
            "runs": runs,
        }
        (out / "tradeoff.json").write_text(json.dumps(record, indent=1) + "\n")

    for problem in (PROBLEMS[name] for name in args.problems):
        mine, started = [], time.perf_counter()
        vary = [knob for knob in args.vary if knob in problem.KNOBS]
        for d, preset, knobs in plan(args.d, args.finest, args.presets, vary, args.vary_at or min(args.d)):
            if args.budget is not None and time.perf_counter() - started > args.budget:
                print(
                    f"budget of {args.budget:g} s spent: {label({'problem': problem.name, 'd': d, 'preset': preset, 'knobs': knobs})} and later runs not started"
                )
                break
            run = {
                "problem": problem.name,
                "quantity": problem.quantity,
                "box": args.box if problem.name == "settling" else None,
                "d": d,
                "preset": preset,
                "knobs": knobs,
            }
            try:
                scene = problem.scene(d, preset, knobs, args)
                run |= {
                    "tau": scene.fluid.tau,
                    "iterations": scene.forcing.iterations,
                    "spacing": scene.forcing.marker_spacing,
                    "storage": scene.fluid.storage,
                    "segments": scene.particles and scene.particles.segments,
                }
                run |= problem.run(scene, args, out / f"{label(run).replace(' ', '_')}.h5")
            except SceneError as err:
                run["refused"] = str(err)
            except FloatingPointError as err:
                run["failed"] = str(err)
            run.setdefault("device", wp.get_device(args.device).name)
            mine.append(run)
            print(
                f"{label(run)}: "
                + (
                    f"{run['value']:.5g} in {run['wall_s']:.1f} s"
                    if "value" in run
                    else run.get("refused") or run["failed"]
                ),
                flush=True,
            )
            runs.append(run)
            save()
        references |= score(mine)
        save()
    report(runs)
    pareto_figure(runs, out / "tradeoff.png")
    print(f"wrote {out}/tradeoff.json and tradeoff.png")


if __name__ == "__main__":
    main()
