"""`warpfib run` and `warpfib resume`: a scene stepped to its end, outputs written as it goes.

A run directory holds:
  scene.toml      the scene text the run was started from
  series.h5       one row per output interval (flushed each time)
  playback.usd    one time sample per output frame (saved each time); a resumed leg clears
                  the frames after its checkpoint and appends its own
  checkpoint.h5   the full state every output.checkpoint steps, at the end, and on Ctrl-C or
                  SIGTERM (atomically replaced), from which `warpfib resume DIR` continues
So a crash loses at most one output interval of series and frames.
"""

import signal
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path

import numpy as np
import warp as wp
from tqdm import tqdm

from warpfib.io.checkpoint import CheckpointError, read_checkpoint, write_checkpoint
from warpfib.io.hdf5 import SeriesFile
from warpfib.scene import Scene
from warpfib.simulation import Simulation

SCENE_FILE, SERIES_FILE, CHECKPOINT_FILE, PLAYBACK_FILE = "scene.toml", "series.h5", "checkpoint.h5", "playback.usd"


class Interrupted(Exception):
    """Ctrl-C or SIGTERM stopped the run after a checkpoint was written."""


@contextmanager
def _terminate_as_interrupt():
    """SIGTERM raises KeyboardInterrupt, so a killed batch job checkpoints like Ctrl-C."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _playback(stack: ExitStack, path, scene, resume_after=None):
    """The USD writer of a run (closed with the stack), or None for a scene without cylinders;
    a resumed run reopens its stage and clears the frames later than its checkpoint."""
    p = scene.particles
    if p is None or p.shape != "cylinder":
        return None
    from warpfib.io.usd import UsdWriter

    try:
        if resume_after is not None and path.is_file():
            return stack.enter_context(UsdWriter.reopen_for_scene(path, scene, resume_after))
        return stack.enter_context(UsdWriter.for_scene(path, scene))
    except ImportError as err:  # usd-core missing: run on, say what is not written
        print(f"warning: no {path.name}: {err}")
        return None


def _loop(sim: Simulation, scene: Scene, out: Path, total: int, series: SeriesFile, playback, progress: bool):
    interval, every = scene.output.interval, scene.output.checkpoint
    checkpoint = out / CHECKPOINT_FILE

    def save():
        write_checkpoint(checkpoint, scene.text, sim.steps, sim.state())

    def output():
        row = sim.observables()
        series.append(row)
        if playback is not None:
            bent = "deflection" in row
            playback.write_frame(
                sim.steps, row["position"], row["quaternion"],
                sim.centerlines() if bent else None, row["delta_w_magnitude"] if bent else None,
            )  # fmt: skip

    if series.rows == 0:
        output()
    bar = tqdm(total=total, initial=sim.steps, unit="step", disable=not progress, dynamic_ncols=True)
    start, first = time.perf_counter(), sim.steps
    try:
        while sim.steps < total:
            chunk = min(interval - sim.steps % interval, total - sim.steps)
            sim.advance(chunk)
            sim.check_diverged()
            if sim.steps % interval == 0 or sim.steps == total:
                output()
            if every and sim.steps % every == 0 and sim.steps < total:  # the end saves anyway
                save()
            wp.synchronize_device(sim.device)
            rate = (sim.steps - first) / (time.perf_counter() - start)
            bar.update(chunk)
            bar.set_postfix(MLUPS=f"{sim.fluid.cells * rate / 1e6:.1f}", t=f"{sim.steps} steps", refresh=False)
    except KeyboardInterrupt:
        bar.close()
        save()
        print(f"interrupted at step {sim.steps}: checkpoint {checkpoint}; continue with: warpfib resume {out}")
        raise Interrupted from None
    bar.close()
    save()


def run(scene: Scene, device=None, out_dir=None, steps=None, progress=True) -> Path:
    """Run `scene` from the start into a run directory; returns the series path."""
    out = Path(out_dir or scene.output.dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / SCENE_FILE).write_text(scene.text, encoding="utf-8")
    sim = Simulation(scene, device)
    total = scene.steps if steps is None else int(steps)
    derived = scene.derived() | {"device": str(sim.device)}
    with ExitStack() as stack:
        series = stack.enter_context(SeriesFile(out / SERIES_FILE, scene.text, derived))
        playback = _playback(stack, out / PLAYBACK_FILE, scene)
        stack.enter_context(_terminate_as_interrupt())
        _loop(sim, scene, out, total, series, playback, progress)
    _report(sim, out)
    return out / SERIES_FILE


def resume(run_dir, device=None, steps=None, progress=True) -> Path:
    """Continue a run directory from its checkpoint; refuses (CheckpointError) and changes
    nothing if the checkpoint is unusable or the scene file differs from the checkpoint's."""
    out = Path(run_dir)
    text, step, state = read_checkpoint(out / CHECKPOINT_FILE)
    scene_file = out / SCENE_FILE
    on_disk = scene_file.read_text(encoding="utf-8") if scene_file.is_file() else text
    if on_disk != text:
        difference = _first_difference(text, on_disk)
        raise CheckpointError(f"{scene_file} differs from the scene in the checkpoint: {difference}")
    scene = Scene.from_text(text, name=out.name)
    sim = Simulation(scene, device)
    try:
        sim.load_state(step, state)
    except (KeyError, ValueError) as err:
        raise CheckpointError(f"{out / CHECKPOINT_FILE} does not fit its scene: {err}") from None
    total = scene.steps if steps is None else int(steps)
    with ExitStack() as stack:
        series = stack.enter_context(SeriesFile.reopen(out / SERIES_FILE, after_step=step))
        playback = _playback(stack, out / PLAYBACK_FILE, scene, resume_after=step)
        stack.enter_context(_terminate_as_interrupt())
        _loop(sim, scene, out, total, series, playback, progress)
    _report(sim, out)
    return out / SERIES_FILE


def _first_difference(a: str, b: str) -> str:
    for number, (x, y) in enumerate(zip(a.splitlines(), b.splitlines()), start=1):
        if x != y:
            return f"line {number}: checkpoint has {x.strip()!r}, file has {y.strip()!r}"
    return "one is longer than the other"


def _report(sim: Simulation, out: Path):
    last = sim.observables()
    if "settling_reynolds" in last and sim.scene.flow is None:
        print(f"step {sim.steps}: settling Reynolds number {np.array2string(last['settling_reynolds'], precision=4)}")
    if "delta_w_magnitude" in last:
        print(f"step {sim.steps}: deflection |dw|/d {np.array2string(last['delta_w_magnitude'], precision=4)}")
        if "tip_deflection" in last:
            print(f"step {sim.steps}: tip deflection w/l {np.array2string(last['tip_deflection'], precision=4)}")
        warning = sim.fiber.warning()
        if warning:
            print(f"warning: {warning}")
    print(f"wrote {out}")
