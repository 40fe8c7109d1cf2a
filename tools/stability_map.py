"""Stability map: tiny settling boxes over the lattice and coupling knobs, each point stable over a
fixed horizon or diverging at step N. `warpfib check` refuses and warns from the map it writes.

    nice -n 19 python tools/stability_map.py [--horizon 1000] [--refine 2] [--only NAME ...]
                                            [--map warpfib/data/stability_map.json]
                                            [--figure docs/img/stability_map.png] [--device cpu]

The sweeps (SWEEPS) vary one knob at a time around a base point (a rigid cylinder, d = 6 cells,
l/d = 4, gamma = 1.25, Ar = 4.15, tau = 0.75, TRT, fp32) plus the slices that matter (tau x Ar,
tau x gamma, tau x d), in the boxes of BOXES. A point diverges when `Simulation.check_diverged`
or a bending step raises, or the fluid's fastest cell passes the lattice sound speed (Mach 1:
a particle slamming into a wall at that speed stays finite but means nothing), checked every
CHECK_EVERY steps; its step is that of the first failed check.
Where a series changes outcome, the edge is bisected --refine times (REFINED).

Writes the map (points, horizon, boxes) that warpfib.stability reads, and a figure; --only
reruns the named sweeps and keeps the other sweeps' points of an existing map.
"""

import argparse
import dataclasses
import json
import math
import subprocess
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warpfib import stability, units
from warpfib.scene import Scene
from warpfib.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
CHECK_EVERY = 10
TAUS = (0.505, 0.51, 0.52, 0.55, 0.75, 1.5, 3.0)
ARS = (1.0, 4.15, 30.0, 300.0, 3000.0, 1e4)
GAMMAS = (1.05, 1.25, 2.0, 10.0)
SIGMAS = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 20.0)
PITCHES = (21, 15, 11, 9, 8)  # cells between array axes: solids fraction 0.05 to 0.35 at d = 6
SHEAR_WALL_SPEED = 0.01
JITTER = 0.3  # cells of random offset in the array, so that it is not perfectly symmetric
BOXES = (
    "closed, the particle centred in x and y, 1.5 d below the lid: cylinders 6d x 3d x 6d, spheres 3d x 3d x 5d; "
    f"gamma = 1 has no settling: the cylinder sits in a 6d x 3d x 4d shear flow between z walls moving at "
    f"+-{SHEAR_WALL_SPEED} (x and y periodic); solids fractions: a 3 x 3 array of cylinders along x at a pitch p "
    f"(box 5d x 3p x 3p, y and z jittered by up to {JITTER} cells)"
)


@dataclass(frozen=True)
class Point:
    """One scene of the map. sigma None: rigid; pitch None: one particle, else a 3 x 3 array."""

    shape: str = "cylinder"
    d: int = 6
    tau: float = 0.75
    ar: float = 4.15
    gamma: float = 1.25
    sigma: float | None = None
    pitch: int | None = None
    storage: str = "fp32"
    collision: str = "trt"

    def scene(self) -> Scene:
        return Scene.from_text(self.text(), name="stability")

    def text(self) -> str:
        d, cylinder = self.d, self.shape == "cylinder"
        particle = [f'shape = "{self.shape}"', f"diameter = {d}", f"gamma = {self.gamma}"]
        if cylinder:
            particle.append("aspect = 4")
        if self.sigma is not None:
            particle += ["rigid = false", f"segments = {2 * d}"]  # the most 2-cell segments of l = 4d
        groups = [f"Ar = {self.ar}"] if self.gamma > 1.0 else []
        if self.sigma is not None:
            groups.append(f"sigma = {self.sigma}")
        faces = '{ x = "wall", y = "wall", z = "wall" }'
        walls = ""
        if self.pitch is not None:
            box = (5 * d, 3 * self.pitch, 3 * self.pitch)
            rng = np.random.default_rng(0)
            centres = [(2.5 * d, (j + 0.5) * self.pitch, (k + 0.5) * self.pitch) for j in range(3) for k in range(3)]
            centres = np.array(centres) + rng.uniform(-JITTER, JITTER, (9, 3)) * [0.0, 1.0, 1.0]
        elif self.gamma == 1.0:
            box, centres = (6 * d, 3 * d, 4 * d), [(3.0 * d, 1.5 * d, 2.0 * d)]
            faces = '{ x = "periodic", y = "periodic", z = "wall" }'
            v = SHEAR_WALL_SPEED
            walls = f'wall_velocity = {{ "z-" = [{-v}, 0.0, 0.0], "z+" = [{v}, 0.0, 0.0] }}'
        else:
            box = (6 * d, 3 * d, 6 * d) if cylinder else (3 * d, 3 * d, 5 * d)
            centres = [(0.5 * box[0], 0.5 * box[1], box[2] - 1.5 * d)]
        poses = "".join(
            f"[[particles.list]]\nposition = [{x:.4f}, {y:.4f}, {z:.4f}]\naxis = [1.0, 0.0, 0.0]\n"
            for x, y, z in centres
        )
        return "\n".join(
            [
                "[domain]",
                f"size = [{box[0]}, {box[1]}, {box[2]}]",
                f"faces = {faces}",
                walls,
                "[fluid]",
                f"tau = {self.tau}",
                f'collision = "{self.collision}"',
                f'storage = "{self.storage}"',
                "[groups]" if groups else "",
                *groups,
                "[particles]",
                *particle,
                poses,
                "[run]",
                "steps = 1",
                "",
            ]
        )


def probe(point: Point, horizon: int, device=None) -> dict:
    """Run the point's scene for `horizon` steps: the outcome, the first failed check's step and
    the message, and the CPU seconds it took."""
    scene = point.scene()
    start = time.process_time()
    sim = Simulation(scene, device)
    outcome, step, why = "stable", None, ""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unconverged mid-step spins come before the divergence itself
        try:
            while sim.steps < horizon:
                sim.advance(CHECK_EVERY)
                sim.check_diverged()
                fastest = float(np.linalg.norm(sim.fluid.velocity(), axis=-1).max())
                if fastest > units.SOUND_SPEED:
                    raise FloatingPointError(
                        f"fluid speed {fastest:.3g} above the lattice sound speed at step {sim.steps}"
                    )
        except FloatingPointError as err:
            outcome, step, why = "diverged", sim.steps, str(err)
    return (
        stability.coordinates(scene)
        | dataclasses.asdict(point)
        | {
            "outcome": outcome,
            "step": step,
            "why": why,
            "cpu_s": round(time.process_time() - start, 2),
        }
    )


def tau_line(**fixed) -> list:
    return [Point(tau=tau, **fixed) for tau in TAUS]


SWEEPS = {
    "tau x Ar": lambda: [Point(tau=t, ar=a) for t in sorted({*TAUS, 0.62, 1.0}) for a in ARS],
    "tau x gamma": lambda: [Point(tau=t, gamma=g) for t in TAUS for g in (1.0, *GAMMAS) if g != 1.25],
    "tau x d, sphere": lambda: [Point(shape="sphere", tau=t, d=d) for t in TAUS for d in (6, 8, 12)],
    "tau x gamma, sphere": lambda: [Point(shape="sphere", tau=t, gamma=g) for t in TAUS for g in GAMMAS if g != 1.25],
    "tau x d, cylinder": lambda: tau_line(d=9),
    "sigma": lambda: [Point(sigma=s) for s in SIGMAS] + [Point(sigma=s, d=9) for s in SIGMAS[:5]],
    "solids fraction": lambda: [Point(pitch=p) for p in PITCHES],
    "fp16": lambda: tau_line(storage="fp16") + [Point(ar=a, storage="fp16") for a in ARS],
    "bgk": lambda: tau_line(collision="bgk") + [Point(ar=a, collision="bgk") for a in ARS],
}


# knob, offset, which series: bisected in log(knob - offset) where neighbours' outcomes differ
REFINED = (
    ("tau", 0.5, lambda r: r["ar"] == Point.ar),  # the tau window of warpfib.stability
    ("ar", 0.0, lambda r: True),  # the settling-speed limit
    ("sigma", 0.0, lambda r: r["sigma"] is not None),  # the flexibility limit
)


def refine(rows: list, steps: int, run) -> list:
    """Bisect `steps` times between neighbours of a series whose outcomes differ (REFINED)."""
    added = []
    for knob, offset, chosen in REFINED:
        series = {}
        for row in filter(chosen, rows + added):
            series.setdefault(tuple((k, row[k]) for k in Point.__dataclass_fields__ if k != knob), []).append(row)
        for key, members in series.items():
            for _ in range(steps):
                members.sort(key=lambda r: r[knob])
                edges = [(a, b) for a, b in zip(members, members[1:]) if a["outcome"] != b["outcome"]]
                for a, b in edges:
                    middle = offset + math.sqrt((a[knob] - offset) * (b[knob] - offset))
                    row = run(Point(**dict(key), **{knob: float(f"{middle:.4g}")}))
                    members.append(row)
                    added.append(row)
    return added


def _base(**knobs):
    """A filter: points at the base but for the given knobs (callables of the point)."""
    fixed = {
        "shape": "cylinder",
        "d": 6,
        "ar": 4.15,
        "gamma": 1.25,
        "sigma": None,
        "pitch": None,
        "storage": "fp32",
        "collision": "trt",
    }
    return lambda r: all(knobs[k](r[k]) if k in knobs else r[k] == v for k, v in fixed.items())


ANY = lambda value: True  # noqa: E731
NU = r"$\tau - 1/2$"
# title, which points, x and y of a point, axis labels, log axes
PANELS = (
    (
        "cylinder d = 6, gamma = 1.25",
        _base(ar=ANY),
        lambda r: r["tau"] - 0.5,
        lambda r: r["ar"],
        NU,
        "Ar",
        (True, True),
    ),
    (
        "cylinder d = 6 (gamma = 1: in shear)",
        _base(gamma=ANY),
        lambda r: r["tau"] - 0.5,
        lambda r: r["gamma"],
        NU,
        r"$\gamma$",
        (True, True),
    ),
    (
        "gamma = 1.25: cylinders (o) and spheres (s)",
        _base(d=ANY, shape=ANY),
        lambda r: r["tau"] - 0.5,
        lambda r: r["d"],
        NU,
        "d [cells]",
        (True, False),
    ),
    (
        "sphere d = 6",
        _base(gamma=ANY, shape=lambda v: v == "sphere"),
        lambda r: r["tau"] - 0.5,
        lambda r: r["gamma"],
        NU,
        r"$\gamma$",
        (True, True),
    ),
    (
        "flexible cylinder, tau = 0.75",
        _base(sigma=lambda v: v is not None, d=ANY),
        lambda r: r["sigma"],
        lambda r: r["d"],
        r"$\sigma$",
        "d [cells]",
        (True, False),
    ),
    (
        "3 x 3 cylinder array, d = 6",
        _base(pitch=lambda v: v is not None),
        lambda r: r["solids_fraction"],
        lambda r: 1.0,
        r"solids fraction $\phi$",
        "",
        (False, False),
    ),
    (
        "fp16 storage, TRT",
        _base(ar=ANY, storage=lambda v: v == "fp16"),
        lambda r: r["tau"] - 0.5,
        lambda r: r["ar"],
        NU,
        "Ar",
        (True, True),
    ),
    (
        "BGK collision, fp32",
        _base(ar=ANY, collision=lambda v: v == "bgk"),
        lambda r: r["tau"] - 0.5,
        lambda r: r["ar"],
        NU,
        "Ar",
        (True, True),
    ),
)


def figure(rows: list, horizon: int, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 4, figsize=(15, 7))
    for ax, (title, chosen, x, y, xlabel, ylabel, log) in zip(axes.flat, PANELS):
        for outcome, colour in (("stable", "tab:green"), ("diverged", "tab:red")):
            for shape, marker in (
                ("cylinder", "o" if outcome == "stable" else "x"),
                ("sphere", "s" if outcome == "stable" else "+"),
            ):
                points = [r for r in rows if chosen(r) and r["outcome"] == outcome and r["shape"] == shape]
                if points:
                    ax.scatter(
                        [x(r) for r in points], [y(r) for r in points], marker=marker, c=colour, s=22, label=outcome
                    )
        ax.set_xscale("log" if log[0] else "linear")
        ax.set_yscale("log" if log[1] else "linear")
        ax.set_title(title, fontsize="small")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles[:2], labels[:2], loc="upper right", fontsize="small")
    fig.suptitle(f"Stability map: stable over {horizon} steps (green) or diverged (red); tools/stability_map.py")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--horizon", type=int, default=1000, help="steps a stable point runs")
    parser.add_argument("--refine", type=int, default=2, help="bisections of each tau edge")
    parser.add_argument("--only", nargs="+", choices=list(SWEEPS), default=None)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--map", default=str(stability.MAP_PATH))
    parser.add_argument("--figure", default=str(ROOT / "docs" / "img" / "stability_map.png"))
    args = parser.parse_args()
    path = Path(args.map)
    kept = []
    if args.only and path.is_file():
        kept = [r for r in json.loads(path.read_text())["points"] if r["sweep"] not in args.only]
    rows = list(kept)
    started = time.process_time()

    def save():
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=False
        )
        record = {
            "command": "nice -n 19 python tools/stability_map.py " + f"--horizon {args.horizon} --refine {args.refine}",
            "commit": commit.stdout.strip(),
            "device": args.device,
            "horizon": args.horizon,
            "check_every": CHECK_EVERY,
            "boxes": BOXES,
            "points": rows,
        }
        path.write_text(json.dumps(record, indent=1) + "\n")

    for name, make in SWEEPS.items():
        if args.only and name not in args.only:
            continue

        def run(point, name=name):
            row = probe(point, args.horizon, args.device) | {"sweep": name}
            what = row["outcome"] if row["step"] is None else f"diverged at step {row['step']}"
            print(f"{name:20s} {point}: {what} ({row['cpu_s']:.1f} s)", flush=True)
            return row

        done = {}
        for point in make():
            done.setdefault(point, run(point))
        rows += list(done.values())
        rows += refine(list(done.values()), args.refine, run)
        save()
    save()
    figure(rows, args.horizon, Path(args.figure))
    print(f"{len(rows) - len(kept)} points, {time.process_time() - started:.0f} CPU s; wrote {path} and {args.figure}")


if __name__ == "__main__":
    main()
