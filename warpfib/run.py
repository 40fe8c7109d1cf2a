"""`warpfib run` and `warpfib resume`: a scene stepped to its target, outputs written as it goes.

A run directory holds:
  scene.toml      the scene text the run was started from
  series.h5       one row per output interval, with its blocks in series.d/, and where fibers
                  break (particles.break_strain) each break (warpfib.io.hdf5)
  playback.usd    one time sample per output frame, with its layers in playback.d/
                  (warpfib.io.usd; scenes with cylinders, where usd-core is installed)
  checkpoint.h5   the full state at the start (step 0: the scene's placement or a bed's), every
                  output.checkpoint steps, at the end and when stopped by Ctrl-C or SIGTERM,
                  with the target step and the device (warpfib.io.checkpoint); `warpfib resume
                  DIR` continues from it
Every file is replaced whole (warpfib.io.atomic), in an order that keeps them consistent: an
output writes its series row, then its frame; a checkpoint follows the outputs of its step and
records how many rows it has seen; the first checkpoint (step 0) is written last when a run
directory is set up. So at any instant — a kill, a full disk — the directory holds complete
files, the series and the stage hold every output up to the last one finished, and `resume`
drops what came after the checkpoint and continues bit-identically on the same device.

One process writes a run directory at a time: `run` and `resume` hold its lock (.lock,
warpfib.io.lock) from before they look at it until they end. A refusal — a directory in use, a
file that disagrees, a file that cannot be written — comes before the first write, so it leaves
every byte as it was; `resume` checks that it can write every file it will write first.
"""

import math
import shutil
import time
from contextlib import nullcontext
from dataclasses import replace
from pathlib import Path

import numpy as np
import warp as wp
from tqdm import tqdm

from warpfib.impeller import check_clear_of_particles
from warpfib.io.atomic import OutputError, is_temporary, parts_folder, reason, remove_temporaries, writable, write_text
from warpfib.io.checkpoint import Checkpoint, CheckpointError, read_checkpoint, write_checkpoint
from warpfib.io.hdf5 import SeriesFile
from warpfib.io.lock import LOCK_FILE, RunLock
from warpfib.io.rundir import CHECKPOINT_FILE, PLAYBACK_FILE, PLOTS_FOLDER, SCENE_FILE, SERIES_FILE
from warpfib.preflight import device_named
from warpfib.scene import Scene
from warpfib.simulation import Simulation
from warpfib.stop import StopRequest
from warpfib.tank import centre_height

TICK_SECONDS = 1.0  # the loop advances in chunks of about this much work: the bar ticks, signals are read


class RunError(ValueError):
    """A run that cannot start or continue; the message says why and what to do."""


class Interrupted(Exception):
    """Ctrl-C or SIGTERM stopped the run after a checkpoint was written."""


class _Alone:
    """The processes of a run when there is one: it is the root, which writes the run directory.
    A run over several (warpfib.parallel.team.Team) has rank 0 write the directory and share what
    it read, and all of them agree on each chunk of steps."""

    root, size = True, 1

    def device(self, requested):
        """The device this process runs on, for the one asked for (None: Warp's preferred)."""
        return requested

    def recorded(self, requested, device) -> str:
        """The device the checkpoint names, for a resume to ask for."""
        return str(device)

    def share(self, value):
        """The root's value, on every process."""
        return value

    def agree(self, chunk: int, stop: bool) -> tuple:
        """The root's chunk of steps, and whether some process was asked to stop."""
        return chunk, stop

    def simulation(self, scene, device) -> Simulation:
        return Simulation(scene, device)


ALONE = _Alone()


def run(
    scene: Scene, device=None, out_dir=None, steps=None, progress=True, overwrite=False, stop=None, team=ALONE
) -> Path:
    """Run `scene` from the start into a new run directory (an existing one only with
    `overwrite`, and not while another process writes it); returns the series path. RunError
    before anything is written if the device or the directory cannot be used; SceneError if the
    impeller would start inside a particle. team: the processes of the run [this one alone]."""
    check_clear_of_particles(scene)
    out = Path(out_dir or scene.output.dir)
    requested, device = device, device_named(team.device(device))
    target = scene.steps if steps is None else _steps(steps, 0)
    if team.root:
        _check_target(out, overwrite)  # before the lock is made: a refusal leaves no trace
    with _stopping(stop) as stop, _locked(out, team, new=True):
        outputs = checkpoint = None
        sim = team.simulation(scene, device)
        start = sim.state()  # the whole start, which the scene text alone may not give (a bed's poses)
        first = sim.observables()  # the step-0 row, on every process (its sums are over all)
        if team.root:
            stage_writer = _stage_writer(scene)  # imported before the directory is set up: it takes a while
            _clear(out, overwrite)
            write_text(out / SCENE_FILE, scene.text)
            outputs = _Outputs.create(out, scene, scene.derived() | {"device": str(device)}, stage_writer, first)
            checkpoint = Checkpoint(
                scene.text, 0, target, team.recorded(requested, device), 0, -1, outputs.files, start
            )
            write_checkpoint(out / CHECKPOINT_FILE, checkpoint)  # last: it makes the directory resumable
        checkpoint = team.share(checkpoint and replace(checkpoint, state={}))  # the others need no arrays
        return _advance(sim, out, checkpoint, outputs or _Outputs.elsewhere(checkpoint), stop, progress, team, first)


def resume(run_dir, device=None, steps=None, progress=True, stop=None, team=ALONE) -> Path:
    """Continue a run directory from its checkpoint to its target (or to `steps`); on the
    recorded device unless told another. RunError or OutputError, every file as it was, unless
    no other process writes the directory, checkpoint, scene.toml, series and stage are all there
    and agree, and every file it will write can be written. team: as for `run`; a checkpoint of
    any number of processes continues on any number, bit-identically."""
    out = Path(run_dir)
    with _locked(out, team):
        return _resume(out, device, steps, progress, stop, team)


def _resume(out: Path, device, steps, progress, stop, team) -> Path:
    checkpoint, scene = _checked_by_root(out, team)
    target = checkpoint.target if steps is None else _steps(steps, checkpoint.step)
    asked = device or checkpoint.device
    device = device_named(team.device(asked))
    recorded = team.recorded(asked, device)
    if recorded != checkpoint.device and team.root:
        print(f"warning: the run was on {checkpoint.device}; on {recorded} it does not continue bit-identically")
    if checkpoint.step == target:
        if team.root:
            print(f"{out} is at its target, step {target}; nothing to do (--steps N goes further)")
        return out / SERIES_FILE
    if team.root:
        _check_writable(out, checkpoint)
    sim = team.simulation(scene, device)
    try:
        sim.load_state(checkpoint.step, checkpoint.state)  # at step 0 too: the start may be a bed's, not the scene's
    except (KeyError, ValueError) as err:
        raise RunError(f"{out / CHECKPOINT_FILE} does not fit its scene: {err}") from None
    with _stopping(stop) as stop:
        outputs = _Outputs.elsewhere(checkpoint)
        if team.root:
            remove_temporaries(out)  # left by a killed writer (the output folders clear their own)
            outputs = _Outputs.reopen(out, scene, checkpoint)
        if (target, recorded) != (checkpoint.target, checkpoint.device):
            checkpoint = replace(checkpoint, target=target, device=recorded)
            if team.root:
                write_checkpoint(out / CHECKPOINT_FILE, checkpoint)  # should the run stop before its next one
        return _advance(sim, out, checkpoint, outputs, stop, progress, team)


def _locked(out: Path, team, new=False):
    """The lock of the run directory `out` on the root (warpfib.io.lock); `new`: made first if
    it is not there."""
    if not team.root:
        return nullcontext()
    if new:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputError(out, reason(err)) from None
    elif not out.is_dir():
        raise RunError(f"no run directory at {out}")
    return RunLock(out)


def _check_writable(out: Path, checkpoint: Checkpoint):
    """OutputError naming the first file that resuming would write or remove but cannot: the
    folders, the checkpoint, the outputs and their parts, the temporary files left behind."""
    paths = [out, out / CHECKPOINT_FILE]
    for name in checkpoint.outputs:
        folder = parts_folder(out / name)
        paths += [out / name, folder, *(sorted(folder.iterdir()) if folder.is_dir() else ())]
    paths += [path for path in sorted(out.iterdir()) if is_temporary(path)]
    for path in paths:
        writable(path)


def _checked_by_root(out: Path, team) -> tuple:
    """check_run_directory on the root; the other processes get its checkpoint without the
    populations (which the root hands out a slab each) and the scene."""
    if team is ALONE:
        return check_run_directory(out)
    checkpoint = scene = None
    if team.root:
        checkpoint, scene = check_run_directory(out)
    shared = None if checkpoint is None else replace(checkpoint, state=_without_populations(checkpoint.state))
    shared = team.share(shared)
    return checkpoint or shared, scene or Scene.from_text(shared.scene, name=out.name)


def _without_populations(state: dict) -> dict:
    return {key: value for key, value in state.items() if key != "fluid/populations"}


def check_run_directory(out: Path) -> tuple:
    """(checkpoint, scene) of a run directory whose files all agree, else RunError naming what
    is wrong. Reads only."""
    if not out.is_dir():
        raise RunError(f"no run directory at {out}")
    scene_file = out / SCENE_FILE
    if not (out / CHECKPOINT_FILE).is_file():
        raise RunError(_no_checkpoint(out))
    try:
        checkpoint = read_checkpoint(out / CHECKPOINT_FILE)
    except CheckpointError as err:
        raise RunError(str(err)) from None
    if not scene_file.is_file():
        raise RunError(f"{scene_file} is missing; the run directory must keep the scene it started from")
    try:
        on_disk = scene_file.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise RunError(f"{scene_file} is not UTF-8 text (byte {err.start}: {err.reason})") from None
    except OSError as err:
        raise RunError(f"{scene_file} cannot be read: {reason(err)}") from None
    if on_disk != checkpoint.scene:
        raise RunError(
            f"{scene_file} differs from the scene in the checkpoint: {_first_difference(checkpoint.scene, on_disk)}"
        )
    scene = Scene.from_text(checkpoint.scene, name=out.name)
    if checkpoint.rows > 0 and not checkpoint.digests:
        raise RunError(
            f"{out / CHECKPOINT_FILE} records no digests of the outputs it follows (written before warpfib "
            "recorded them), so what it would carry forward cannot be checked; resume it with the "
            "warpfib that wrote it"
        )
    try:
        if SERIES_FILE in checkpoint.outputs:
            SeriesFile.check(
                out / SERIES_FILE,
                checkpoint.scene,
                checkpoint.rows,
                checkpoint.last_output,
                _digests_of(checkpoint, SERIES_FILE),
            )
        if PLAYBACK_FILE in checkpoint.outputs:
            from warpfib.io.usd import UsdWriter

            UsdWriter.check(out / PLAYBACK_FILE, checkpoint.last_output, _digests_of(checkpoint, PLAYBACK_FILE))
    except ImportError as err:
        raise RunError(f"{out / PLAYBACK_FILE} cannot be continued: {err}") from None
    except ValueError as err:  # SeriesError, StageError
        raise RunError(str(err)) from None
    return checkpoint, scene


def _digests_of(checkpoint: Checkpoint, name: str) -> dict:
    """The digests the checkpoint keeps of the part files of output `name` (those in its folder)."""
    folder = parts_folder(Path(name)).name
    return {path: digest for path, digest in checkpoint.digests.items() if path.startswith(f"{folder}/")}


def _no_checkpoint(out: Path) -> str:
    """Why a directory without a usable checkpoint cannot be resumed, and what to do: start
    again over it only where it holds no output yet (a run stopped while it set up)."""
    path, scene_file = out / CHECKPOINT_FILE, out / SCENE_FILE
    what = "is not a file" if path.exists() else "is a broken link" if path.is_symlink() else "is missing"
    parts = (parts_folder(out / SERIES_FILE), parts_folder(out / PLAYBACK_FILE))
    outputs = [
        p
        for folder in parts
        if folder.is_dir()
        for p in folder.iterdir()
        if not p.name.startswith(("static", "manifest"))
    ]
    if outputs or not scene_file.is_file():  # rows or frames (the set-up writes the stage's static layers)
        return (
            f"{path} {what}, so {out} cannot be resumed; its outputs are left as they are "
            f"(keep them, and start a new run with another --out)"
        )
    return (
        f"{path} {what}: the run stopped before its first output; start it again with "
        f"warpfib run {scene_file} --out {out} --overwrite"
    )


def _stopping(stop):
    """The caller's StopRequest (already entered), else one for the run's duration."""
    return StopRequest() if stop is None else nullcontext(stop)


def _steps(steps, start: int) -> int:
    if int(steps) <= start:
        raise RunError(f"--steps {steps}: the run must go past step {start}")
    return int(steps)


def _check_target(out: Path, overwrite: bool):
    """RunError unless `out` can take a new run: absent, empty, or (with `overwrite`) a folder."""
    if out.exists() and not out.is_dir():
        raise RunError(f"{out} is a file, not a run directory")
    if not overwrite and out.is_dir() and any(path.name != LOCK_FILE for path in out.iterdir()):
        raise RunError(f"{out} is not empty (an earlier run?); choose another --out or pass --overwrite")


def _clear(out: Path, overwrite: bool):
    """The locked folder `out` emptied for a new run: with `overwrite`, the files a run writes
    there are removed (and nothing else), once every one of them is known to be removable."""
    _check_target(out, overwrite)
    series, playback = out / SERIES_FILE, out / PLAYBACK_FILE
    written = [
        out / SCENE_FILE,
        series,
        parts_folder(series),
        playback,
        parts_folder(playback),
        out / CHECKPOINT_FILE,
        out / PLOTS_FOLDER,
        *(path for path in out.iterdir() if is_temporary(path)),
    ]
    for path in [out, *written]:
        for part in [path, *(sorted(path.rglob("*")) if path.is_dir() and path != out else ())]:
            writable(part)
    for path in written:
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


class _Outputs:
    """The series and the stage of a run, written at each output, and what they hold."""

    def __init__(self, series, playback, rows: int, last_output: int):
        self.series, self.playback = series, playback
        self.rows, self.last_output = rows, last_output
        self.files = (SERIES_FILE,) + ((PLAYBACK_FILE,) if playback is not None else ())

    @classmethod
    def create(cls, out: Path, scene: Scene, derived: dict, stage_writer, first: dict) -> "_Outputs":
        """The outputs of a new run; `first`: its first row, which sets the series' datasets."""
        series = SeriesFile(out / SERIES_FILE, scene.text, derived, first, scene.units, scene.breaks)
        playback = None if stage_writer is None else stage_writer.for_scene(out / PLAYBACK_FILE, scene)
        return cls(series, playback, 0, -1)

    @classmethod
    def elsewhere(cls, checkpoint: Checkpoint) -> "_Outputs":
        """The outputs as a process other than the root keeps them: it counts and writes nothing."""
        return cls(None, None, checkpoint.rows, checkpoint.last_output)

    @classmethod
    def reopen(cls, out: Path, scene: Scene, checkpoint: Checkpoint) -> "_Outputs":
        """The outputs of a run resumed from `checkpoint`, cut to what it had seen."""
        series = SeriesFile.reopen(out / SERIES_FILE, checkpoint.rows, scene.units, checkpoint.step)
        playback = None
        if PLAYBACK_FILE in checkpoint.outputs:
            from warpfib.io.usd import UsdWriter

            playback = UsdWriter.reopen(out / PLAYBACK_FILE, checkpoint.last_output)
        return cls(series, playback, checkpoint.rows, checkpoint.last_output)

    def digests(self) -> dict:
        """Part file -> digest of the rows and frames it holds (warpfib.io.checkpoint.Checkpoint)."""
        found = self.series.digests()
        if self.playback is not None:
            found |= self.playback.digests(self.last_output)
        return found

    def write(self, sim: Simulation, row=None) -> dict:
        """The output of the current step: its series row (`row`, else made now), then its frame
        (a row is made on every process of a run: its sums are over all); returns the row."""
        row = sim.observables() if row is None else row
        events = _new_breaks(sim)
        if self.series is not None:
            self.series.append(row, events)
        if self.playback is not None:
            _write_frame(self.playback, sim, row)
        self.rows, self.last_output = self.rows + 1, sim.steps
        return row

    def write_breaks(self, sim: Simulation):
        """The breaks since the last output, before a checkpoint (which a resume cuts them to)."""
        events = _new_breaks(sim)
        if self.series is not None and events is not None:
            self.series.append_events(events)


def _new_breaks(sim: Simulation):
    """The breaks since the last call (on every process, as the rows are made), None where fibers do not break."""
    return sim.new_breaks() if sim.scene.breaks else None


def _write_frame(playback, sim: Simulation, row: dict):
    """One playback frame: the cylinders (bent where they bend) and the impeller's turn."""
    p = sim.scene.particles
    if p is not None and p.shape == "cylinder":
        bent = "deflection" in row
        playback.write_frame(
            sim.steps,
            row["position"],
            row["quaternion"],
            sim.centerlines() if bent else None,
            row["delta_w_magnitude"] if bent else None,
            row.get("body_segments"),
        )
    if "impeller_revolutions" in row:
        playback.write_impeller(sim.steps, 2.0 * math.pi * row["impeller_revolutions"])


def _stage_writer(scene: Scene):
    """UsdWriter for a scene with cylinders or an impeller, None for one without or where
    usd-core is missing (the run goes on and says what it does not write)."""
    p = scene.particles
    if (p is None or p.shape != "cylinder") and scene.impeller is None:
        return None
    try:
        from warpfib.io import usd

        usd.load_pxr()
    except ImportError as err:
        print(f"warning: no {PLAYBACK_FILE}: {err}")
        return None
    return usd.UsdWriter


def _advance(
    sim: Simulation,
    out: Path,
    checkpoint: Checkpoint,
    outputs: _Outputs,
    stop: StopRequest,
    progress: bool,
    team=ALONE,
    first=None,
):
    """Step from the checkpoint to its target, writing outputs and checkpoints; a stop request
    ends it between steps with a checkpoint (Interrupted). first: the row of the checkpoint's
    step where it is already made."""
    scene, target = sim.scene, checkpoint.target
    interval, every = scene.output.interval, scene.output.checkpoint
    saved = checkpoint.step
    stopping = False

    def save():
        nonlocal saved
        outputs.write_breaks(sim)
        state = sim.state()
        if team.root:
            write_checkpoint(
                out / CHECKPOINT_FILE,
                replace(
                    checkpoint,
                    step=sim.steps,
                    rows=outputs.rows,
                    last_output=outputs.last_output,
                    state=state,
                    digests=outputs.digests(),
                ),
            )
        saved = sim.steps

    bar = _Progress(sim, target, progress and team.root)
    try:
        if sim.steps % interval == 0 and outputs.last_output < sim.steps:
            bar.observed(outputs.write(sim, first))  # step 0, or a resumed step that is an output step
        while sim.steps < target:
            chunk, stopping = team.agree(
                min(bar.chunk(), interval - sim.steps % interval, target - sim.steps), stop.requested
            )
            if stopping:
                break
            start = time.perf_counter()
            sim.advance(chunk)
            sim.check_diverged()
            wp.synchronize_device(sim.device)
            bar.advanced(chunk, time.perf_counter() - start)
            if sim.steps % interval == 0 or sim.steps == target:
                bar.observed(outputs.write(sim))
            if every and sim.steps % every == 0:
                save()
        if saved != sim.steps:
            save()
    except OutputError as err:
        raise err.at(sim.steps, saved) from None
    finally:
        bar.close()
    _, stopping = team.agree(0, stopping or stop.requested)
    if stopping:
        if team.root:
            print(
                f"interrupted at step {sim.steps} of {target}: checkpoint {out / CHECKPOINT_FILE}; "
                f"continue with: warpfib resume {out}"
            )
        raise Interrupted
    last = sim.observables()  # on every process: its sums are over all
    if team.root:
        _report(sim, last, out, bar)
    return out / SERIES_FILE


class _Progress:
    """The progress bar of a run and its speed. The loop advances in chunks of about
    TICK_SECONDS of work, so the bar moves even between distant outputs. The rate, the ETA and
    the final speed line all count the steps after the first chunk (one step, which compiles
    the kernels), so tqdm's own rate, which would count that step, is left out of the bar. A
    tank run's bar also shows the power number and <z_p>/H of the last row written, read from
    that row (the device is read no more often than the rows are written)."""

    FORMAT = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]"

    def __init__(self, sim: Simulation, target: int, enabled: bool):
        self.sim, self.target = sim, target
        self.bar = tqdm(
            total=target,
            initial=sim.steps,
            unit="step",
            disable=not enabled,
            dynamic_ncols=True,
            bar_format=self.FORMAT,
        )
        self.chunks = 0
        self.steps, self.seconds = 0, 0.0  # after the first chunk
        self.seconds_per_step = None
        self.dt = sim.scene.units.dt if sim.scene.units is not None else None
        self.measured = ""  # of the last row written

    def chunk(self) -> int:
        return 1 if self.seconds_per_step is None else max(1, int(TICK_SECONDS / self.seconds_per_step))

    def advanced(self, steps: int, seconds: float):
        self.seconds_per_step = seconds / steps
        self.chunks += 1
        if self.chunks > 1:
            self.steps, self.seconds = self.steps + steps, self.seconds + seconds
        self.bar.set_postfix_str(self.postfix(self.sim.steps), refresh=False)
        self.bar.update(steps)

    def observed(self, row: dict):
        """The last row written: a tank's Po (total; NaN at step 0, "…") and <z_p>/H, as its
        result lines give them (`_report_tank`)."""
        if "power_number" not in row:
            return
        po = float(row["power_number"])
        fields = [f"Po {po:.3g}" if math.isfinite(po) else "Po …"]
        if "position" in row:
            height = centre_height(row["position"], self.sim.scene.domain.shape[2], row.get("body_segments"))
            fields.append(f"<z_p>/H {height:.3g}")
        self.measured = ", ".join(fields)
        self.bar.set_postfix_str(self.postfix(self.sim.steps), refresh=False)

    def rate(self) -> float:
        """Steps a second after the first chunk; NaN before."""
        return self.steps / self.seconds if self.seconds else float("nan")

    def postfix(self, step: int) -> str:
        """What the bar shows after its count at `step`: the ETA, steps/s and MLUPS ("…" until
        the first chunk is past), the physical time where the scene has units, and a tank's last row."""
        fields = ["ETA …, … step/s, … MLUPS"]
        if self.steps:
            fields = [
                f"ETA {tqdm.format_interval((self.target - step) / self.rate())}, {self.rate():.3g} step/s, "
                f"{self.mlups():.3g} MLUPS"
            ]
        if self.dt is not None:
            fields.append(f"t {step * self.dt:.4g} s")
        if self.measured:
            fields.append(self.measured)
        return ", ".join(fields)

    def speed(self) -> str:
        """The final speed line, from the same steps as the bar's rate."""
        return f"speed: {self.rate():.4g} steps/s, {self.mlups():.4g} MLUPS on {self.sim.device} (after the first step)"

    def mlups(self) -> float:
        return self.sim.fluid.block.cells * self.rate() / 1e6

    def close(self):
        self.bar.close()


def _first_difference(a: str, b: str) -> str:
    for number, (x, y) in enumerate(zip(a.splitlines(), b.splitlines()), start=1):
        if x != y:
            return f"line {number}: checkpoint has {x.strip()!r}, file has {y.strip()!r}"
    return "one is longer than the other"


def _describe(values, segments=None) -> str:
    """One number, or the mean and range over the particles (the bodies held, where fibers
    break: `segments`, per body slot)."""
    values = np.atleast_1d(np.asarray(values, dtype=np.float64))
    if segments is not None:
        values = values[np.asarray(segments) > 0]
    if values.size == 1:
        return f"{values[0]:.4g}"
    return f"mean {values.mean():.4g}, {values.min():.4g} to {values.max():.4g} over {values.size} particles"


def _report_tank(out: Path, step: int):
    """A tank run's result lines, from its series' last row (warpfib.tank): the power numbers
    over the last output interval and the mean centre height."""
    from warpfib.tank import TankRun, mean_height

    tank = TankRun.load(out)
    po = ", ".join(f"{name} {values[-1]:.4g}" for name, values in tank.power_number.items())
    print(f"step {step}: power number Po over the last output interval: {po}")
    if tank.position is not None:
        print(f"step {step}: mean centre height <z_p>/H {mean_height(tank)[-1]:.4g}")


def _report(sim: Simulation, last: dict, out: Path, bar: _Progress):
    held = last.get("body_segments")
    if sim.scene.impeller is not None:
        _report_tank(out, sim.steps)
    elif "settling_reynolds" in last and sim.scene.flow is None:
        print(f"step {sim.steps}: settling Reynolds number, measured {_describe(last['settling_reynolds'], held)}")
    if "delta_w_magnitude" in last:
        print(f"step {sim.steps}: deflection |dw|/d {_describe(last['delta_w_magnitude'], held)}")
        if "tip_deflection" in last:
            tip = np.linalg.norm(last["tip_deflection"], axis=-1)
            print(f"step {sim.steps}: tip deflection |w(l/2)|/l {_describe(tip, held)}")
        strain = _describe(last["bending_strain_max"], held)
        print(f"step {sim.steps}: largest joint bending strain kappa d/2 {strain}")
        warning = sim.fiber.warning()
        if warning:
            print(f"warning: {warning}")
    if "breaks" in last:
        print(
            f"step {sim.steps}: {int(last['breaks'])} breaks, {int(last['fiber_count'])} bodies of mean length "
            f"{float(last['mean_length']):.4g} segments"
        )
    if bar.steps:
        print(bar.speed())
    print(f"wrote {out}")
