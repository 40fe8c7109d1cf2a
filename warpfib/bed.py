"""The settled bed a stirred tank starts from (Derksen 2020, §4 and Fig. 8).

`settle` runs a tank scene without its [impeller] from the scene's random non-overlapping
placement until the particles rest on the bottom, in checks one window apart
(`warpfib.run.run`, then `resume`: a call continues the bed directory where the last one
stopped, bit-identically on the same device). A call runs at most its budget of steps. The bed
is at rest (`Rest`) when all of these hold:
  fallen      the bed has run at least the time the tallest start centre takes to fall to d/2
              above the floor at the Stokes settling bound v_s (the scene's
              `settling_velocity`, which a lone body does not outrun), (z_max(0) - d/2) / v_s;
  stationary  over the last window (the time to fall WINDOW_FALL diameters at v_s, in whole
              output intervals) the mean and the highest centre height each vary by less than
              STILL d;
  slow        over that window no centre gets farther from where it was at its start than
              REST v_s times the window: every body's mean speed is below REST v_s. (Speeds
              at one instant do not tell: every body is slow at the start, and a body rattling
              in a contact can read half of v_s without going anywhere.)
Only a bed at rest gets its BED_FILE: the bodies' state, in the checkpoint format, small enough
to keep next to the scenes.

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
from warpfib.io.rundir import CHECKPOINT_FILE, SERIES_FILE
from warpfib.run import RunError, resume, run
from warpfib.scene import Scene, SceneError
from warpfib.scene.overrides import without_table

BED_FILE = "bed.h5"
REST = 0.01  # slow: every body's mean speed over the window below this fraction of the Stokes bound
STILL = 0.005  # stationary: mean and highest centre heights vary by less than this many d over the window
WINDOW_FALL = 2.0  # the window: the time to fall this many diameters at the Stokes bound
BUDGET = 10  # a call without a budget: this many times the least time to rest (the fall plus one window)


def bed_scene(scene: Scene) -> Scene:
    """The scene of a tank's bed: the same text without its [impeller]."""
    if scene.particles is None or scene.settling_velocity() is None:
        raise SceneError("a bed needs free [particles] that settle: heavier than the liquid (gamma > 1), under gravity")
    if scene.breaks:
        raise SceneError(
            "particles.break_strain: a bed settles whole fibers; settle the scene without it, then run the "
            "scene that breaks --from-bed that bed"
        )
    return Scene.from_text(without_table(scene.text, "impeller"), name=scene.name)


def fastest_fraction(scene: Scene, velocity) -> float:
    """The fastest body's speed over the scene's Stokes settling bound."""
    return float(np.linalg.norm(np.asarray(velocity), axis=-1).max() / scene.settling_velocity())


def start_drop(scene: Scene) -> float:
    """How far the tallest start centre is above the lowest a body can rest at, d/2 over the floor."""
    p = scene.particles
    return max(float(np.max(p.positions[:, 2])) - 0.5 * p.diameter, 0.0)


def window_steps(scene: Scene) -> int:
    """The window over which a resting bed's heights stay put: the time to fall WINDOW_FALL
    diameters at the Stokes bound, in whole output intervals."""
    interval = scene.output.interval
    return interval * math.ceil(WINDOW_FALL * scene.particles.diameter / scene.settling_velocity() / interval)


def default_budget(scene: Scene) -> int:
    return math.ceil(BUDGET * (start_drop(scene) / scene.settling_velocity() + window_steps(scene)))


@dataclasses.dataclass(frozen=True)
class Rest:
    """The rest criteria of a bed at `step`; the window's numbers are NaN while the series does
    not span it."""

    step: int
    drop: float  # the tallest start centre's height over d/2, cells
    bound: float  # the Stokes settling bound, cells a step
    window: int  # steps
    mean_change: float  # range of the mean centre height over the window, d
    top_change: float  # range of the highest centre height over the window, d
    farthest: float  # the farthest any centre got from where it was at the window's start, cells

    @property
    def fall(self) -> float:
        """The least time to rest, steps: the drop at the Stokes bound."""
        return self.drop / self.bound

    @property
    def fallen(self) -> bool:
        return self.step >= self.fall

    @property
    def stationary(self) -> bool:
        return bool(self.mean_change < STILL and self.top_change < STILL)  # NaN: not yet

    @property
    def mean_speed(self) -> float:
        """The farthest-moving body's mean speed over the window, in the Stokes bound."""
        return self.farthest / self.window / self.bound

    @property
    def slow(self) -> bool:
        return bool(self.mean_speed < REST)  # NaN: not yet

    @property
    def holds(self) -> bool:
        return self.fallen and self.stationary and self.slow

    def summary(self) -> str:
        """Which criteria hold, in one line."""
        return ", ".join(f"{name} {_verdict(getattr(self, name))}" for name in ("fallen", "stationary", "slow"))

    def lines(self) -> list:
        """One line a criterion: whether it holds, and its numbers."""
        if math.isnan(self.mean_change):
            heights = speeds = f"the series does not span the window of {self.window} steps yet"
        else:
            heights = (
                f"over the last {self.window} steps the mean centre height varied by {self.mean_change:.3g} d, "
                f"the highest by {self.top_change:.3g} d (each < {STILL:g} d)"
            )
            speeds = (
                f"over the last {self.window} steps no centre got farther than {self.farthest:.3g} cells from "
                f"where it was: a mean speed of {100 * self.mean_speed:.3g} % of the Stokes settling bound "
                f"at most (< {100 * REST:g} %)"
            )
        return [
            f"  fallen {_verdict(self.fallen)}: step {self.step}, at least {math.ceil(self.fall)} needed for the "
            f"tallest start centre to fall {self.drop:.4g} cells (to d/2 above the floor) at the Stokes settling "
            f"bound {self.bound:.4g} cells a step",
            f"  stationary {_verdict(self.stationary)}: {heights}",
            f"  slow {_verdict(self.slow)}: {speeds}",
        ]


def _verdict(ok: bool) -> str:
    return "holds" if ok else "fails"


def rest_of(scene: Scene, out) -> Rest:
    """The rest criteria of the bed of `scene` (a bed scene) in run directory `out`, at its last
    series row."""
    window, d = window_steps(scene), scene.particles.diameter
    with h5py.File(Path(out) / SERIES_FILE, "r") as f:
        steps = f["series/step"][:]
        positions = f["series/position"][np.searchsorted(steps, steps[-1] - window) :]  # the window's rows
    changes = [math.nan] * 3
    if steps[0] <= steps[-1] - window:
        heights = positions[:, :, 2]
        moved = np.linalg.norm(positions - positions[0], axis=-1)
        changes = np.ptp(heights.mean(axis=1)) / d, np.ptp(heights.max(axis=1)) / d, moved.max()
    bound = scene.settling_velocity()
    return Rest(int(steps[-1]), start_drop(scene), bound, window, *map(float, changes))


def settle(scene: Scene, out, device=None, budget=None, progress=True, stop=None) -> Rest:
    """Settle the particles of `scene` (its impeller left out) into a bed in run directory
    `out`, continuing the bed there if `out` holds one of this scene, for at most `budget`
    steps [default_budget]; returns the rest criteria at the end. A bed at rest already is
    left as it is. `stop`: the run's StopRequest (warpfib.run)."""
    bed = bed_scene(scene)
    out = Path(out)
    step = _bed_step(bed, out)
    if step:
        rest = rest_of(bed, out)
        if rest.holds:
            _write_bed(out)
            return rest
    end = (step or 0) + (default_budget(bed) if budget is None else int(budget))
    window = window_steps(bed)
    while True:
        target = min(((step or 0) // window + 1) * window, end)  # checks on whole windows, and at the budget's end
        if step is None:
            run(bed, device, out, steps=target, progress=progress, stop=stop)
        else:
            resume(out, device, steps=target, progress=progress, stop=stop)
        step = target
        rest = rest_of(bed, out)
        print(f"bed at step {step}: {rest.summary()}")
        if rest.holds:
            _write_bed(out)
        if rest.holds or step >= end:
            return rest


def _bed_step(bed: Scene, out: Path):
    """The step of the bed in `out`, None if there is none yet; RunError if it is another scene's."""
    if not (out / CHECKPOINT_FILE).is_file():
        return None
    checkpoint = read_checkpoint(out / CHECKPOINT_FILE)
    if checkpoint.scene != bed.text:
        raise RunError(f"{out} holds the bed of another scene (or other --set keys); choose another --out")
    return checkpoint.step


def _write_bed(out: Path):
    last = read_checkpoint(out / CHECKPOINT_FILE)
    bodies = {k: v for k, v in last.state.items() if k.startswith("bodies/")}
    write_checkpoint(out / BED_FILE, dataclasses.replace(last, state=bodies))


def on_bed(scene: Scene, path) -> Scene:
    """`scene` with the particle poses of the bed at `path` (a bed directory at rest, its
    BED_FILE, or any checkpoint of the same particles); SceneError if the bed does not fit the
    scene or a bed directory has not come to rest."""
    path = Path(path)
    if path.is_dir():
        if not (path / BED_FILE).is_file():
            if not (path / CHECKPOINT_FILE).is_file():
                raise SceneError(f"{path} is not a bed directory: it holds neither {BED_FILE} nor {CHECKPOINT_FILE}")
            step = read_checkpoint(path / CHECKPOINT_FILE).step
            raise SceneError(
                f"the bed in {path} has not come to rest (step {step}, no {BED_FILE}); settle it "
                f"further with warpfib bed SCENE --out {path}"
            )
        path = path / BED_FILE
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
    if path.name != BED_FILE and fraction >= REST:
        print(
            f"warning: {path} is not a bed at rest: at step {step} its fastest body moves at "
            f"{100 * fraction:.3g} % of the Stokes settling bound"
        )
    placed = dataclasses.replace(p, positions=state["bodies/position"], quaternions=state["bodies/quat"], settled=True)
    return dataclasses.replace(scene, particles=placed)
