"""Playback of fibers that break: one mesh per body slot, each holding only its own body's
points and invisible while its slot holds none; fragments appear from the frame they appear."""

import numpy as np
import pytest
from rundirs import BREAKING_ROD
from test_usd import validation_problems

from warpfib.io.tubes import straight_centerlines
from warpfib.io.usd import BODIES, UsdWriter
from warpfib.scene import Scene

Usd = pytest.importorskip("pxr.Usd", reason="needs usd-core (a dependency; absent on the GPU machine)")
Sdf = pytest.importorskip("pxr.Sdf")
UsdGeom = pytest.importorskip("pxr.UsdGeom")

D, L, SEGMENTS, RING, SLOTS = 2.0, 6.0, 3, 8, 6
H = L / SEGMENTS
CENTRES = np.array([[5.0, 5.0, 5.0 + 3.0 * k] for k in range(SLOTS)])
# frame 0: two fibers as built; frame 10: fiber 0 broke at joint 1, its last 2 segments in slot 2
FRAMES = {0: [3, 3, 0, 0, 0, 0], 10: [1, 3, 2, 0, 0, 0]}


def centerlines(segments) -> np.ndarray:
    """(slots, n_s + 1, 3) body-frame edge points of straight bodies, NaN past each one's own."""
    lines = np.full((SLOTS, SEGMENTS + 1, 3), np.nan)
    for slot, count in enumerate(segments):
        if count:
            lines[slot, : count + 1] = straight_centerlines(count * H, count)[0]
    return lines


def write(writer, steps, frames=FRAMES):
    for step in steps:
        segments = frames[step]
        quats = np.tile([0.0, 0.0, 0.0, 1.0], (SLOTS, 1))
        writer.write_frame(step, CENTRES, quats, centerlines(segments), np.zeros(SLOTS), segments)


def body(stage, slot):
    return UsdGeom.Mesh(stage.GetPrimAtPath(f"{BODIES}/b{slot:06d}"))


def assert_frames(path, frames=FRAMES):
    stage = Usd.Stage.Open(str(path))
    for step, segments in frames.items():
        for slot, count in enumerate(segments):
            mesh = body(stage, slot)
            visibility = mesh.ComputeVisibility(step)
            assert visibility == (UsdGeom.Tokens.inherited if count else UsdGeom.Tokens.invisible), (step, slot)
            if not count:
                continue
            points = np.array(mesh.GetPointsAttr().Get(step))
            assert points.shape == ((count + 1) * RING, 3)  # only its own rings
            local = (points - CENTRES[slot]).reshape(count + 1, RING, 3)
            rings = np.broadcast_to(((np.arange(count + 1) - count / 2) * H)[:, None], local.shape[:2])
            np.testing.assert_allclose(local[..., 0], rings, atol=1e-5)
            np.testing.assert_allclose(np.hypot(local[..., 1], local[..., 2]), D / 2, rtol=1e-6)
            faces = np.array(mesh.GetFaceVertexCountsAttr().Get(step))
            indices = np.array(mesh.GetFaceVertexIndicesAttr().Get(step))
            assert len(faces) == count * RING + 2 and faces.sum() == len(indices)
            assert indices.max() == len(points) - 1
    return stage


def test_a_fragment_is_invisible_until_it_breaks_off_and_holds_only_its_points(tmp_path):
    path = tmp_path / "run.usd"
    with UsdWriter(path, (10, 10, 30)) as writer:
        writer.add_bodies(D, L, SEGMENTS, SLOTS, RING)
        write(writer, FRAMES)
    stage = assert_frames(path)
    assert validation_problems(stage) == []


def test_every_clip_shows_every_body_held(tmp_path, monkeypatch):
    """Visibility and topology are written where they change and in each clip's first frame:
    with a clip a frame, the frames after the break still show every body."""
    monkeypatch.setattr("warpfib.io.usd.CLIP_BYTES", 1)
    frames = FRAMES | {20: FRAMES[10], 30: FRAMES[10]}
    with UsdWriter(tmp_path / "run.usd", (10, 10, 30)) as writer:
        writer.add_bodies(D, L, SEGMENTS, SLOTS, RING)
        write(writer, frames, frames)
    assert len(list((tmp_path / "run.d").glob("0*.usd"))) == 4  # a clip a frame
    assert_frames(tmp_path / "run.usd", frames)


def test_a_frame_writes_only_what_changed_within_a_clip(tmp_path):
    with UsdWriter(tmp_path / "run.usd", (10, 10, 30)) as writer:
        writer.add_bodies(D, L, SEGMENTS, SLOTS, RING)
        write(writer, [0, 10])
        writer.write_frame(
            20, CENTRES, np.tile([0.0, 0.0, 0.0, 1.0], (SLOTS, 1)), centerlines(FRAMES[10]), None, FRAMES[10]
        )
    clip = Sdf.Layer.FindOrOpen(str(tmp_path / "run.d" / "000000.usd"))  # the one clip

    def samples(slot, name):
        return clip.ListTimeSamplesForPath(f"{BODIES}/b{slot:06d}.{name}")

    assert samples(5, "visibility") == [0.0]  # empty throughout
    assert samples(2, "visibility") == [0.0, 10.0] and samples(2, "faceVertexCounts") == [10.0]  # broke off at 10
    assert samples(0, "faceVertexCounts") == [0.0, 10.0]  # shortened at 10
    assert samples(1, "faceVertexCounts") == [0.0] and samples(1, "points") == [0.0, 10.0, 20.0]
    stage = Usd.Stage.Open(str(tmp_path / "run.usd"))
    assert body(stage, 2).ComputeVisibility(20) == UsdGeom.Tokens.inherited


def test_a_reopened_stage_of_bodies_goes_on_from_its_checkpoint(tmp_path):
    path = tmp_path / "run.usd"
    with UsdWriter(path, (10, 10, 30)) as writer:
        writer.add_bodies(D, L, SEGMENTS, SLOTS, RING)
        write(writer, FRAMES)
        digests = writer.digests(0)
    UsdWriter.check(path, 0, digests)
    with UsdWriter.reopen(path, 0) as writer:  # the frame at 10 is cut, then written again
        stage = Usd.Stage.Open(str(path))
        assert body(stage, 2).ComputeVisibility(10) == UsdGeom.Tokens.invisible
        del stage  # let go of its layers: USD would hand the old ones to the next Open
        write(writer, [10])
    assert_frames(path)


def test_body_frames_are_checked(tmp_path):
    with UsdWriter(tmp_path / "run.usd", (10, 10, 30)) as writer:
        writer.add_bodies(D, L, SEGMENTS, SLOTS, RING)
        quats = np.tile([0.0, 0.0, 0.0, 1.0], (SLOTS, 1))
        with pytest.raises(ValueError, match="segments"):
            writer.write_frame(0, CENTRES, quats, centerlines(FRAMES[0]))
        with pytest.raises(ValueError, match="whole numbers from 0 to 3"):
            writer.write_frame(0, CENTRES, quats, centerlines(FRAMES[0]), segments=[4, 0, 0, 0, 0, 0])
        with pytest.raises(ValueError, match="not finite"):
            writer.write_frame(0, CENTRES, quats, centerlines([1, 3, 0, 0, 0, 0]), segments=[2, 3, 0, 0, 0, 0])


def test_the_stage_of_a_scene_that_breaks_has_a_slot_a_segment(tmp_path):
    second = "[[particles.list]]\nposition = [8.0, 5.0, 4.0]\naxis = [1.0, 0.0, 0.0]\n"
    text = BREAKING_ROD + second
    with UsdWriter.for_scene(tmp_path / "run.usd", Scene.from_text(text)):
        pass
    stage = Usd.Stage.Open(str(tmp_path / "run.usd"))
    assert len(stage.GetPrimAtPath(BODIES).GetChildren()) == 2 * 3
    assert not stage.GetPrimAtPath("/World/Particles/Cylinders")
    assert body(stage, 5).ComputeVisibility(0) == UsdGeom.Tokens.invisible
