"""The settled bed a stirred tank starts from (Derksen 2020, §4 and Fig. 8).

`settle` runs a tank scene without its [impeller] from the scene's random non-overlapping
placement until the particles rest on the bottom: in chunks of REST_CHECK viscous times
(`warpfib.run.run`, then `resume`), until the fastest body moves at less than REST of the
Stokes settling bound (the scene's `settling_velocity`) or the step limit is reached. The run
directory is an ordinary one; its BED_FILE holds only the bodies' state, in the checkpoint
format, small enough to keep next to the scenes.

`on_bed` gives a tank scene the poses of a bed: any bed of the same particles in the same box,
flexible or not (the bodies are the same; deflections start at zero), so one bed serves every
σ. The liquid starts at rest, as it nearly is over a resting bed.
"""

import dataclasses
import math
from pathlib import Path

import h5py
import numpy as np

from warpfib.io.checkpoint import read_checkpoint, write_checkpoint
from warpfib.run import CHECKPOINT_FILE, SERIES_FILE, resume, run
from warpfib.scene import Scene, SceneError
from warpfib.scene.overrides import without_table

BED_FILE = "bed.h5"
REST = 0.01  # the fastest body below this fraction of the Stokes settling bound: at rest
REST_CHECK = 10.0  # viscous times d^2 / nu between rest checks


def bed_scene(scene: Scene) -> Scene:
    """The scene of a tank's bed: the same text without its [impeller]."""
    if scene.particles is None or scene.settling_velocity() is None:
        raise SceneError("a bed needs free [particles] that settle: heavier than the liquid (gamma > 1), under gravity")
    return Scene.from_text(without_table(scene.text, "impeller"), name=scene.name)


def fastest_fraction(scene: Scene, velocity) -> float:
    """The fastest body's speed over the scene's Stokes settling bound."""
    return float(np.linalg.norm(np.asarray(velocity), axis=-1).max() / scene.settling_velocity())


def settle(scene: Scene, out, device=None, max_steps=None, progress=True, stop=None) -> float:
    """Settle the particles of `scene` (its impeller left out) into a bed in run directory `out`,
    or further if `out` holds a bed of this scene already; returns the fastest body's speed over
    the Stokes bound at the end (< REST: at rest). `stop`: the run's StopRequest (warpfib.run)."""
    bed = bed_scene(scene)
    out = Path(out)
    p, interval = bed.particles, bed.output.interval
    check = interval * math.ceil(REST_CHECK * p.diameter**2 / bed.fluid.viscosity / interval)
    limit = bed.steps if max_steps is None else int(max_steps)
    started = (out / CHECKPOINT_FILE).is_file()
    steps = read_checkpoint(out / CHECKPOINT_FILE).step if started else 0
    while True:
        if steps < limit:
            steps = min(steps + check, limit)
            if started:
                resume(out, device, steps=steps, progress=progress, stop=stop)
            else:
                run(bed, device, out, steps=steps, progress=progress, stop=stop)
            started = True
        with h5py.File(out / SERIES_FILE, "r") as f:
            fraction = fastest_fraction(bed, f["series/velocity"][-1])
        print(f"bed at step {steps}: fastest body at {100 * fraction:.3g} % of the Stokes settling bound")
        if fraction < REST or steps >= limit:
            break
    last = read_checkpoint(out / CHECKPOINT_FILE)
    bodies = {k: v for k, v in last.state.items() if k.startswith("bodies/")}
    write_checkpoint(out / BED_FILE, dataclasses.replace(last, state=bodies))
    return fraction


def on_bed(scene: Scene, path) -> Scene:
    """`scene` with the particle poses of the bed at `path` (a bed directory, its BED_FILE, or any
    checkpoint of the same particles); SceneError if the bed does not fit the scene."""
    path = Path(path)
    if path.is_dir():
        path = path / BED_FILE if (path / BED_FILE).is_file() else path / CHECKPOINT_FILE
    checkpoint = read_checkpoint(path)
    step, state = checkpoint.step, checkpoint.state
    bed, p = Scene.from_text(checkpoint.scene, name="bed"), scene.particles
    if p is None:
        raise SceneError(f"--from-bed {path}: the scene has no [particles] to place on a bed")
    have = (scene.domain.shape, p.shape, p.count, p.diameter, p.length, p.gamma)
    b = bed.particles
    given = None if b is None else (bed.domain.shape, b.shape, b.count, b.diameter, b.length, b.gamma)
    if given != have:
        names = "box, shape, count, diameter, length, gamma"
        raise SceneError(f"--from-bed {path}: the bed's particles ({names}: {given}) are not the scene's ({have})")
    fraction = fastest_fraction(scene, state["bodies/velocity"])
    if fraction >= REST:
        print(f"warning: the bed in {path} is not at rest at step {step}: its fastest body moves at "
              f"{100 * fraction:.3g} % of the Stokes settling bound; settle it longer (warpfib bed ... --steps)")  # fmt: skip
    placed = dataclasses.replace(p, positions=state["bodies/position"], quaternions=state["bodies/quat"])
    return dataclasses.replace(scene, particles=placed)
