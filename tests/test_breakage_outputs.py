"""Outputs of runs whose fibers break: per-slot series rows, the break events of the series
(appended at each output and checkpoint, cut on resume), and the tank analysis over the bodies
held. The rows and events are made here, as the breakage core hands them over."""

import h5py
import numpy as np
import pytest

from rundirs import BREAKING_ROD

from warpfib import tank
from warpfib.io.hdf5 import BREAK_EVENT, EVENTS, SeriesFile, export
from warpfib.run import Interrupted, _Alone, resume, run
from warpfib.scene import Scene
from warpfib.simulation import Simulation

SEGMENTS = 3  # n_s of the fibers below
FIBERS = 2
SLOTS = FIBERS * SEGMENTS


def breakage_row(step, segments, parent, breaks):
    """An output row of a breakage scene of FIBERS fibers: per slot, empty slots zero."""
    segments = np.asarray(segments, dtype=np.int32)
    held = segments > 0
    position = np.where(held[:, None], np.arange(SLOTS * 3, dtype=np.float64).reshape(SLOTS, 3) + 1.0, 0.0)
    lengths = np.bincount(segments[held], minlength=SEGMENTS + 1).astype(np.int64)
    return {
        "step": np.int64(step),
        "time": np.float64(step),
        "position": position,
        "delta_w_magnitude": np.where(held, 0.1 * np.arange(SLOTS), 0.0),
        "body_segments": segments,
        "body_parent": np.asarray(parent, dtype=np.int32),
        "fiber_count": np.int64(held.sum()),
        "mean_length": np.float64(segments[held].mean()),
        "length_distribution": lengths,
        "breaks": np.int64(breaks),
    }


ROWS = [
    breakage_row(0, [3, 3, 0, 0, 0, 0], [-1, -1, -1, -1, -1, -1], 0),
    breakage_row(10, [1, 3, 2, 0, 0, 0], [-1, -1, 0, -1, -1, -1], 1),
    breakage_row(20, [1, 1, 1, 2, 1, 0], [-1, -1, 2, 1, 2, -1], 3),
]


def events(*rows):
    return np.array(list(rows), dtype=BREAK_EVENT)


def test_breakage_rows_and_events_are_written_and_cut_on_reopen(tmp_path):
    path = tmp_path / "series.h5"
    series = SeriesFile(path, "scene", {"viscosity": 0.1}, ROWS[0], breakage=True)
    with h5py.File(path) as f:
        assert f[EVENTS].shape == (0,) and f[EVENTS].maxshape == (None,)
    series.append(ROWS[0])
    series.append(ROWS[1], events((7, 2, 0, 1, 0.031)))
    # the core's field order need not be the file's: fields are taken by name
    other_order = np.array([(0.05, 1, 1, 3, 9)], dtype=[(n, BREAK_EVENT[n]) for n in reversed(BREAK_EVENT.names)])
    series.append_events(other_order)
    series.append(ROWS[2], events((15, 4, 2, 1, 0.06)))
    with h5py.File(path) as f:
        got = f[EVENTS][:]
        assert got.dtype == BREAK_EVENT and "joint" in f[EVENTS].attrs["units"]
        assert list(got["step"]) == [7, 9, 15] and list(got["body"]) == [2, 3, 4]
        assert list(got["parent"]) == [0, 1, 2] and got["strain"][1] == 0.05
        s = f["series"]
        assert s["position"].shape == (3, SLOTS, 3) and s["body_segments"].dtype == np.int32
        np.testing.assert_array_equal(s["length_distribution"][2], [0, 4, 1, 0])
        assert list(s["fiber_count"][:]) == [2, 3, 5] and list(s["breaks"][:]) == [0, 1, 3]
        for name in ("body_segments", "body_parent", "fiber_count", "mean_length", "length_distribution", "breaks"):
            assert s[name].attrs["units"]
    export(path, tmp_path / "one.h5")
    with h5py.File(tmp_path / "one.h5") as f:
        np.testing.assert_array_equal(f[EVENTS][:], got)
    # a resume from the checkpoint at step 10 (two rows): the events after it are cut, then go on
    again = SeriesFile.reopen(path, 2, step=10)
    again.append(ROWS[2], events((12, 4, 2, 1, 0.07)))
    with h5py.File(path) as f:
        assert list(f[EVENTS]["step"]) == [7, 9, 12] and len(f["series/step"]) == 3


def test_a_series_without_breakage_has_no_events_and_takes_none(tmp_path):
    row = {"step": np.int64(0), "time": np.float64(0.0)}
    series = SeriesFile(tmp_path / "series.h5", "scene", {}, row)
    series.append(row)
    with h5py.File(tmp_path / "series.h5") as f:
        assert EVENTS not in f and "breakage" not in f
    with pytest.raises(ValueError, match="without breakage/events"):
        series.append(row, events((1, 2, 0, 1, 0.1)))


def tank_series(path, rows):
    """A tank run's series whose rows are `rows` with the tank keys added."""
    derived = {
        "cells": (20, 20, 40),
        "revolutions_per_step": 0.01,
        "ramp_steps": 0,
        "diameter": 2.0,
        "length": 6.0,
        "particle_volume": np.pi * 6.0,
        "segments": SEGMENTS,
        "viscosity": 0.1,
        "impeller_diameter": 10.0,
    }
    quaternion = np.tile([0.0, 0.0, 0.0, 1.0], (SLOTS, 1))
    made = []
    for row in rows:
        made.append(
            row
            | {
                "position": np.where(
                    row["body_segments"][:, None] > 0, [[10.0, 10.0, 5.0 + 5 * k] for k in range(SLOTS)], 0.0
                ),
                "quaternion": quaternion,
                "impeller_revolutions": np.float64(row["step"] * 0.01),
                "power_number": np.float64(1.0),
                "power_number_fluid": np.float64(0.9),
                "power_number_solids": np.float64(0.1),
                "torque_steps": np.zeros((2, 2)),
            }
        )
    series = SeriesFile(path / "series.h5", "scene", derived, made[0], breakage=True)
    for row in made:
        series.append(row)
    return made


def test_the_tank_analysis_counts_the_bodies_held(tmp_path):
    """<z_p>/H and <dw>/d are over the bodies held (not the empty slots' zeros), and the solids
    fraction profile holds the fibers' whole volume, the fragments' c / n_s each, before and
    after breaks: sum phi A dz = 2 fibers' volume within 1e-12."""
    made = tank_series(tmp_path, ROWS)
    run = tank.TankRun.load(tmp_path)
    for row, height, deflection in zip(made, tank.mean_height(run), tank.mean_deflection(run)):
        held = row["body_segments"] > 0
        assert height == pytest.approx(row["position"][held, 2].mean() / 40.0, rel=1e-12)
        assert deflection == pytest.approx(row["delta_w_magnitude"][held].mean(), rel=1e-12)
    for rows in ([0], [2], [0, 1, 2]):
        z, phi = tank.solids_fraction_profile(run, np.isin(np.arange(3), rows))
        solids = phi.sum() * 20 * 20 * (40 / 48)
        assert solids == pytest.approx(FIBERS * np.pi * 6.0, rel=1e-12)
    centres, density = tank.height_pdf(run, [2])
    assert (density * (centres[1] - centres[0])).sum() == pytest.approx(1.0)
    assert np.isfinite(tank.deflection_profile(run, [1, 2])[1]).sum() > 0


class Breaking(Simulation):
    """The simulation of a scene that can break (break_strain 0.3, which the rod never reaches:
    its rows and centrelines one per body slot, the fiber in slot 0, the others empty) that
    reports made-up breaks from the steps alone (so a resumed one reports the same breaks as
    one run straight)."""

    def __init__(self, scene, device=None):
        super().__init__(scene, device)
        self.reported = self.steps

    def load_state(self, step, state):
        super().load_state(step, state)
        self.reported = self.steps

    def new_breaks(self):
        steps = [k for k in range(self.reported + 1, self.steps + 1) if k % 3 == 1]
        self.reported = self.steps
        return events(*((k, 1 + k % 2, 0, 1, 0.01 * k) for k in steps))


class FakeCore(_Alone):
    def simulation(self, scene, device):
        return Breaking(scene, device)


def event_steps(out):
    with h5py.File(out / "series.h5") as f:
        return list(f[EVENTS]["step"])


def test_a_run_appends_its_breaks_and_a_resume_keeps_them_once(tmp_path, capsys):
    scene = Scene.from_text(BREAKING_ROD, name="rod")
    straight, split = tmp_path / "straight", tmp_path / "split"
    run(scene, "cpu", straight, progress=False, team=FakeCore())
    assert event_steps(straight) == [1, 4, 7, 10, 13, 16, 19]
    report = capsys.readouterr().out  # over the one body held, not its two empty slots
    assert "step 20: 0 breaks, 1 bodies of mean length 3 segments" in report
    assert "over 3 particles" not in report and "step 20: deflection |dw|/d " in report
    run(scene, "cpu", split, steps=10, progress=False, team=FakeCore())
    assert event_steps(split) == [1, 4, 7, 10]
    at_10 = (split / "checkpoint.h5").read_bytes()
    resume(split, "cpu", steps=20, progress=False, team=FakeCore())
    assert event_steps(split) == event_steps(straight)
    (split / "checkpoint.h5").write_bytes(at_10)  # as if killed after step 20 with the checkpoint at 10
    resume(split, "cpu", progress=False, team=FakeCore())
    assert event_steps(split) == event_steps(straight)
    with h5py.File(straight / "series.h5") as f, h5py.File(split / "series.h5") as g:
        np.testing.assert_array_equal(f[EVENTS][:], g[EVENTS][:])
        assert f["series/position"].shape == (5, SEGMENTS, 3)
    assert playback(straight) == playback(split)
    visibility, points = playback(straight)[20]
    assert visibility == ("inherited", "invisible", "invisible") and points == ((SEGMENTS + 1) * 16, 0, 0)


def playback(out) -> dict:
    """Step -> (visibility, point count) of each body slot of a run's stage."""
    from pxr import Usd, UsdGeom

    from warpfib.io.usd import BODIES

    stage = Usd.Stage.Open(str(out / "playback.usd"))
    meshes = [UsdGeom.Mesh(prim) for prim in stage.GetPrimAtPath(BODIES).GetChildren()]
    return {
        step: (
            tuple(str(mesh.ComputeVisibility(step)) for mesh in meshes),
            tuple(len(mesh.GetPointsAttr().Get(step) or ()) for mesh in meshes),
        )
        for step in range(0, 21, 5)
    }


class StopAfterFirstStep:
    """A stop request that comes once the run is past step 0: the run stops at step 1, between outputs."""

    def __init__(self):
        self.sims = []

    @property
    def requested(self):
        return any(sim.steps >= 1 for sim in self.sims)


def test_breaks_between_outputs_are_written_with_the_checkpoint(tmp_path):
    stop = StopAfterFirstStep()

    class Watched(_Alone):
        def simulation(self, scene, device):
            stop.sims.append(Breaking(scene, device))
            return stop.sims[-1]

    out = tmp_path / "run"
    with pytest.raises(Interrupted):
        run(Scene.from_text(BREAKING_ROD, name="rod"), "cpu", out, progress=False, stop=stop, team=Watched())
    assert event_steps(out) == [1]  # step 1 is no output step: the checkpoint took it
    resume(out, "cpu", progress=False, team=FakeCore())
    assert event_steps(out) == [1, 4, 7, 10, 13, 16, 19]


def test_a_scene_that_does_not_break_asks_for_no_breaks(tmp_path):
    class Unasked(Simulation):
        def new_breaks(self):
            raise AssertionError("new_breaks called in a scene whose fibers do not break")

    class Core(_Alone):
        def simulation(self, scene, device):
            return Unasked(scene, device)

    scene = Scene.from_text(BREAKING_ROD.replace("break_strain = 0.3\n", ""), name="rod")
    run(scene, "cpu", tmp_path / "run", steps=5, progress=False, team=Core())
    with h5py.File(tmp_path / "run" / "series.h5") as f:
        assert EVENTS not in f and len(f["series/step"]) == 2


def test_a_fragment_fills_only_its_own_length_of_the_profile():
    """A vertical fiber of 3 segments (l = 6) split into 1 + 2: the 1-segment body centred at z = 11
    fills [10, 12] and the 2-segment one at z = 23 fills [21, 25], each with its volume."""
    up = np.array([0.0, -np.sqrt(0.5), 0.0, np.sqrt(0.5)])  # body x1 -> world z
    position = np.full((1, SLOTS, 3), np.nan)
    position[0, :2] = [[10.0, 10.0, 11.0], [10.0, 10.0, 23.0]]
    segments = np.array([[1, 2, 0, 0, 0, 0]])
    run = tank.TankRun(
        name="split",
        derived={"cells": (20, 20, 40), "diameter": 2.0, "length": 6.0, "particle_volume": np.pi * 6.0, "segments": 3},
        step=np.array([0]),
        revolutions=None,
        position=position,
        quaternion=np.tile(up, (1, SLOTS, 1)),
        delta_w=None,
        power_number={},
        torque_steps=None,
        segments=segments,
    )
    z, phi = tank.solids_fraction_profile(run, np.array([True]), bins=40)
    layer = 20 * 20 * 1.0  # cells of a 1-cell bin
    filled = z * 40
    for low, high, volume in ((10, 12, np.pi * 2.0), (21, 25, np.pi * 4.0)):
        inside = (filled > low) & (filled < high)
        assert (phi[inside] * layer).sum() == pytest.approx(volume, rel=1e-12)
    assert np.all(phi[~((filled > 10) & (filled < 12)) & ~((filled > 21) & (filled < 25))] == 0)
