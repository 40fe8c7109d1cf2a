"""USD playback stage: prims, time samples, tube geometry, clips, reopening, compliance, a killed run's stage."""

import subprocess
import sys
import time

import numpy as np
import pytest

from warpfib.bodies import quat_rotate_inverse
from warpfib.io.tubes import straight_centerlines, tube_points, tube_topology
from warpfib.io.usd import DEFORMATION_COLOR_TOP, StageError, UsdWriter, colormap_rgb
from warpfib.scene import Scene

Usd = pytest.importorskip("pxr.Usd", reason="needs usd-core (a dependency; absent on the GPU machine)")
UsdGeom = pytest.importorskip("pxr.UsdGeom")

DOMAIN = (40, 30, 50)
D, L, SEGMENTS, RING = 6.0, 24.0, 20, 16
TURN = np.array([0.0, np.sin(0.4), 0.0, np.cos(0.4)])  # 0.8 rad about y


def bent(sag: float, count: int = 1) -> np.ndarray:
    """(count, n_s + 1, 3) body-frame centrelines sagging by `sag` along y at the middle."""
    line = np.repeat(straight_centerlines(L, SEGMENTS), count, axis=0)
    line[..., 1] = sag * (1.0 - (2.0 * line[..., 0] / L) ** 2)
    return line


def write_run(path, frames=3):
    """Two cylinders (the second bending more each frame), an impeller and a slice, `frames` outputs."""
    with UsdWriter(path, DOMAIN, meters_per_unit=1e-4, time_codes_per_second=1000.0) as writer:
        writer.add_cylinders(D, L, SEGMENTS, 2, RING)
        writer.add_impeller(
            [[0, 0, 0], [5, 0, 0], [0, 5, 0], [0, 0, 5]], [3, 3], [0, 1, 2, 0, 2, 3], center=(20, 15, 10)
        )
        for frame in range(frames):
            step = 100 * frame
            centerlines = np.concatenate([bent(0.0), bent(0.5 * frame)])
            writer.write_frame(
                step, [[10, 15, 25], [30, 15, 25]], [TURN, [0, 0, 0, 1]], centerlines, [0.0, 0.05 * frame]
            )
            writer.write_impeller(step, 0.5 * frame)
            writer.write_slice(step, ("y", 15.5), np.full((DOMAIN[2], DOMAIN[0]), 0.01 * frame))
    return [100 * frame for frame in range(frames)]


def cylinder_points(stage, step) -> np.ndarray:
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Particles/Cylinders"))
    return np.array(mesh.GetPointsAttr().Get(step)).reshape(-1, SEGMENTS + 1, RING, 3)


def test_stage_holds_box_cylinders_impeller_and_slice_with_one_sample_per_frame(tmp_path):
    path = tmp_path / "run.usd"
    steps = write_run(path)
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 1e-4
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode(), stage.GetTimeCodesPerSecond()) == (0, 200, 1000)
    assert stage.GetDefaultPrim().GetPath() == "/World"
    box = UsdGeom.BasisCurves(stage.GetPrimAtPath("/World/Domain"))
    assert np.allclose(np.array(box.GetExtentAttr().Get()), [[0, 0, 0], DOMAIN])
    assert len(box.GetPointsAttr().Get()) == 24
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Particles/Cylinders"))
    assert mesh.GetPointsAttr().GetTimeSamples() == steps
    assert mesh.GetExtentAttr().GetTimeSamples() == steps
    assert mesh.GetFaceVertexCountsAttr().GetNumTimeSamples() == 0  # topology written once
    faces = 2 * (SEGMENTS * RING + 2)
    assert len(mesh.GetFaceVertexCountsAttr().Get()) == faces
    color = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("displayColor")
    assert color.GetInterpolation() == "uniform" and color.GetAttr().GetTimeSamples() == steps
    assert len(color.ComputeFlattened(200)) == faces
    assert np.allclose(color.Get(200)[1], colormap_rgb(0.1, DEFORMATION_COLOR_TOP))
    turn = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Impeller")).GetOrderedXformOps()
    assert [op.GetOpName() for op in turn] == ["xformOp:translate", "xformOp:rotateZ"]
    assert turn[1].GetAttr().GetTimeSamples() == steps
    assert turn[1].Get(200) == pytest.approx(np.degrees(1.0))
    assert UsdGeom.Mesh(stage.GetPrimAtPath("/World/Impeller/Blades")).GetPointsAttr().GetNumTimeSamples() == 0
    plane = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Slices/y_15_5"))
    assert len(plane.GetPointsAttr().Get()) == DOMAIN[0] * DOMAIN[2]
    assert np.allclose(np.array(plane.GetPointsAttr().Get())[:, 1], 15.5)
    assert plane.GetDisplayColorPrimvar().GetAttr().GetTimeSamples() == steps


def test_straight_cylinder_points_lie_at_half_diameter_from_its_axis(tmp_path):
    path = tmp_path / "straight.usda"
    centre = np.array([20.0, 15.0, 25.0])
    with UsdWriter(path, DOMAIN) as writer:
        writer.add_cylinders(D, L, SEGMENTS, 1, RING)
        writer.write_frame(0, [centre], [TURN])
    body = quat_rotate_inverse(TURN, cylinder_points(Usd.Stage.Open(str(path)), 0)[0] - centre)
    assert np.allclose(np.hypot(body[..., 1], body[..., 2]), D / 2, atol=1e-5)
    assert np.allclose(body[..., 0], np.linspace(-L / 2, L / 2, SEGMENTS + 1)[:, None], atol=1e-5)


@pytest.mark.parametrize("centerline", ["sagging", "half circle"])
def test_bending_fiber_moves_between_frames_with_rings_perpendicular_at_half_diameter(tmp_path, centerline):
    """The half circle turns the tangent through body y: the rings must not twist or collapse."""
    if centerline == "sagging":
        shapes = [bent(0.0), bent(2.0)]
    else:
        angle = np.linspace(0.0, np.pi, SEGMENTS + 1)
        circle = np.stack([-np.cos(angle), np.sin(angle), 0 * angle], axis=-1) * L / np.pi
        shapes = [bent(0.0), circle[None]]
    path = tmp_path / "bend.usd"
    with UsdWriter(path, DOMAIN) as writer:
        writer.add_cylinders(D, L, SEGMENTS, 1, RING)
        for step, shape in zip((1, 2), shapes):
            writer.write_frame(step, [[0, 0, 0]], [[0, 0, 0, 1]], shape)
    stage = Usd.Stage.Open(str(path))
    first, second = cylinder_points(stage, 1)[0], cylinder_points(stage, 2)[0]
    assert np.abs(second - first).max() > 1.0
    line = shapes[1][0]
    tangent = np.gradient(line, axis=0)
    tangent /= np.linalg.norm(tangent, axis=-1, keepdims=True)
    radial = second - line[:, None, :]
    assert np.allclose(np.linalg.norm(radial, axis=-1), D / 2, atol=1e-4)
    assert np.abs(np.einsum("krc,kc->kr", radial, tangent)).max() < 1e-4


def test_tube_is_closed_and_faces_outward():
    """The divergence-theorem volume of the tube mesh is the polygonal prism's, and positive."""
    points = tube_points(straight_centerlines(L, SEGMENTS), D, RING)[0]
    counts, indices = tube_topology(SEGMENTS, RING)
    volume, start = 0.0, 0
    for count in counts:
        face = points[indices[start : start + count]]
        for a, b in zip(face[1:-1], face[2:]):  # fan triangles
            volume += np.dot(face[0], np.cross(a, b)) / 6.0
        start += count
    prism = 0.5 * RING * (D / 2) ** 2 * np.sin(2 * np.pi / RING) * L
    assert volume == pytest.approx(prism, rel=1e-9)


def test_deflection_colours_run_from_zero_and_clamp_above_the_top():
    low, top = colormap_rgb(0.0, DEFORMATION_COLOR_TOP), colormap_rgb(DEFORMATION_COLOR_TOP, DEFORMATION_COLOR_TOP)
    assert not np.allclose(low, top)
    assert np.allclose(colormap_rgb(-0.5, DEFORMATION_COLOR_TOP), top)


def validation_problems(stage) -> list:
    """Errors and warnings of USD's stage validators: UsdValidation, which replaced
    UsdUtils.ComplianceChecker (usd-core 26 has no ComplianceChecker; older ones lack UsdValidation)."""
    try:
        from pxr import UsdValidation
    except ImportError:
        from pxr import UsdUtils

        checker = UsdUtils.ComplianceChecker()
        checker.CheckCompliance(stage.GetRootLayer().realPath)
        return checker.GetErrors() + checker.GetFailedChecks() + checker.GetWarnings()
    context = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    problems = (UsdValidation.ValidationErrorType.Error, UsdValidation.ValidationErrorType.Warn)
    return [error.GetErrorAsString() for error in context.Validate(stage) if error.GetType() in problems]


def test_stage_passes_usd_validation(tmp_path):
    path = tmp_path / "run.usd"
    write_run(path)
    assert validation_problems(Usd.Stage.Open(str(path))) == []


KILLED_RUN = """
import os, signal, sys
import numpy as np
from warpfib.io.usd import UsdWriter
writer = UsdWriter(sys.argv[1], (40, 30, 50))
writer.add_cylinders(6.0, 24.0, 4, 1)
for step in (0, 100):
    writer.write_frame(step, [[20, 15, 25]], [[0, 0, 0, 1]])
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_stage_of_a_killed_run_opens_with_its_frames(tmp_path):
    path = tmp_path / "killed.usd"
    subprocess.run([sys.executable, "-c", KILLED_RUN, str(path)], check=False)
    stage = Usd.Stage.Open(str(path))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Particles/Cylinders"))
    assert mesh.GetPointsAttr().GetTimeSamples() == [0, 100]
    assert stage.GetEndTimeCode() == 100


def test_file_format_follows_the_extension(tmp_path):
    for name, magic in (("a.usd", b"PXR-USDC"), ("a.usdc", b"PXR-USDC"), ("a.usda", b"#usda")):
        UsdWriter(tmp_path / name, DOMAIN).close()
        assert (tmp_path / name).read_bytes().startswith(magic)
    with pytest.raises(ValueError, match="must end in"):
        UsdWriter(tmp_path / "a.usdz", DOMAIN)


def test_wrong_shapes_and_order_are_refused(tmp_path):
    with UsdWriter(tmp_path / "a.usd", DOMAIN) as writer:
        with pytest.raises(RuntimeError, match="add_cylinders"):
            writer.write_frame(0, [[0, 0, 0]], [[0, 0, 0, 1]])
        writer.add_cylinders(D, L, SEGMENTS, 2)
        with pytest.raises(ValueError, match=r"centerlines has shape \(1, 21, 3\); expected \(2, 21, 3\)"):
            writer.write_frame(0, np.zeros((2, 3)), [[0, 0, 0, 1]] * 2, bent(0.0))
        with pytest.raises(ValueError, match="axis"):
            writer.write_slice(0, ("w", 1.0), np.zeros((3, 3)))


SCENE = """
[domain]
size = [24, 12, 24]
[fluid]
tau = 0.75
[units]
viscosity = 1e-6
density = 1000.0
diameter = 6e-4
[particles]
shape = "cylinder"
diameter = 6
aspect = 4
[[particles.list]]
position = [12.0, 6.0, 12.0]
[run]
steps = 10
"""


def test_stage_for_a_scene_takes_its_box_si_scale_and_time_step(tmp_path):
    scene = Scene.from_text(SCENE)
    writer = UsdWriter.for_scene(tmp_path / "scene.usd", scene)
    writer.write_frame(0, scene.particles.positions, scene.particles.quaternions)
    writer.close()
    stage = Usd.Stage.Open(str(tmp_path / "scene.usd"))
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(scene.units.dx)
    # one output frame per viewer frame at 24 fps, not real time (1 / dt would play it in microseconds)
    assert stage.GetTimeCodesPerSecond() == 24 * scene.output.interval
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Particles/Cylinders"))
    assert len(mesh.GetPointsAttr().Get(0)) == 2 * RING  # a rigid cylinder: one segment, two rings
    lattice_only = Scene.from_text(SCENE.replace("[units]\nviscosity = 1e-6\ndensity = 1000.0\ndiameter = 6e-4\n", ""))
    writer = UsdWriter.for_scene(tmp_path / "lattice.usd", lattice_only)
    assert writer.stage.GetTimeCodesPerSecond() == 24 * lattice_only.output.interval
    writer.close()


def test_frame_write_time_for_411_bending_fibers(tmp_path):
    """The paper's largest load (411 cylinders, 20 segments, 16 points around): `-s` prints it."""
    count, frames = 411, 8
    rng = np.random.default_rng(0)
    quats = rng.normal(size=(count, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    positions = rng.uniform(0, 200, (count, 3))
    with UsdWriter(tmp_path / "load.usd", (200, 200, 200)) as writer:
        writer.add_cylinders(D, L, SEGMENTS, count, RING)
        times = {}
        for label, shapes in (
            ("straight", [None] * frames),
            ("bending", [bent(0.1 * f, count) for f in range(frames)]),
        ):
            start = time.perf_counter()
            for frame, shape in enumerate(shapes):
                writer.write_frame(frame, positions, quats, shape, np.full(count, 0.01 * frame))
            times[label] = (time.perf_counter() - start) / frames
    print(
        f"\nUSD frame write, 411 cylinders x 20 segments x 16 around (incl. save): "
        f"straight {1e3 * times['straight']:.1f} ms, bending {1e3 * times['bending']:.1f} ms"
    )
    assert times["bending"] < 1.0


def test_stage_says_which_unit_a_time_code_is(tmp_path):
    scene = Scene.from_text(SCENE)
    UsdWriter.for_scene(tmp_path / "scene.usd", scene).close()
    stage = Usd.Stage.Open(str(tmp_path / "scene.usd"))  # held: the layer expires with its stage
    layer = stage.GetRootLayer()
    assert layer.customLayerData["warpfib:timeCodeUnit"] == "lattice step"
    assert layer.customLayerData["warpfib:secondsPerTimeCode"] == pytest.approx(scene.units.dt)
    assert layer.customLayerData["warpfib:stepsPerFrame"] == scene.output.interval
    assert "a time code is one lattice step" in layer.documentation


def test_a_run_of_200_steps_plays_for_its_frames_at_24_a_second(tmp_path):
    """A scene with [units], an output every 10 steps: 21 frames over 200 steps play for
    200 / (24 x 10) s, one output frame per viewer frame; the metadata give the simulated time."""
    text = SCENE.replace("[run]\nsteps = 10", "[run]\nsteps = 200\n[output]\ninterval = 10")
    scene = Scene.from_text(text)
    writer = UsdWriter.for_scene(tmp_path / "run.usd", scene)
    for step in range(0, 201, 10):
        writer.write_frame(step, scene.particles.positions, scene.particles.quaternions)
    writer.close()
    stage = Usd.Stage.Open(str(tmp_path / "run.usd"))
    seconds = (stage.GetEndTimeCode() - stage.GetStartTimeCode()) / stage.GetTimeCodesPerSecond()
    assert seconds == pytest.approx(200 / 240) and stage.GetFramesPerSecond() == 24
    simulated = stage.GetEndTimeCode() * stage.GetRootLayer().customLayerData["warpfib:secondsPerTimeCode"]
    assert simulated == pytest.approx(200 * scene.units.dt)


def test_frames_past_a_clip_go_to_the_next_and_compose_into_one_stage(tmp_path, monkeypatch):
    import warpfib.io.usd as usd

    monkeypatch.setattr(usd, "CLIP_BYTES", 1)  # a clip a frame
    path = tmp_path / "clips.usd"
    steps = write_run(path, frames=4)
    assert sorted(p.name for p in (tmp_path / "clips.d").iterdir()) == [
        "000000.usd",
        "000001.usd",
        "000002.usd",
        "000003.usd",
        "manifest.usd",
        "static.usd",
    ]
    stage = Usd.Stage.Open(str(path))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Particles/Cylinders"))
    assert mesh.GetPointsAttr().GetTimeSamples() == steps
    between = np.array(mesh.GetPointsAttr().Get(150))  # interpolated across the clips of 100 and 200
    assert np.allclose(
        between, 0.5 * (cylinder_points(stage, 100) + cylinder_points(stage, 200)).reshape(-1, 3), atol=1e-4
    )
    turn = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Impeller")).GetOrderedXformOps()[1]
    assert turn.Get(300) == pytest.approx(np.degrees(1.5))


def test_reopened_stage_drops_the_frames_after_its_step_and_writes_on(tmp_path):
    path = tmp_path / "run.usd"
    write_run(path, frames=4)  # frames 0, 100, 200, 300
    UsdWriter.check(path, 300)
    writer = UsdWriter.reopen(path, 150)
    writer.write_frame(
        200, [[11, 15, 25], [30, 15, 25]], [TURN, [0, 0, 0, 1]], np.concatenate([bent(0.0), bent(1.0)]), [0.0, 0.02]
    )
    writer.write_impeller(200, 3.0)
    writer.write_slice(200, ("y", 15.5), np.full((DOMAIN[2], DOMAIN[0]), 0.5))
    writer.close()
    stage = Usd.Stage.Open(str(path))
    assert stage.GetEndTimeCode() == 200
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Particles/Cylinders"))
    assert mesh.GetPointsAttr().GetTimeSamples() == [0, 100, 200]
    assert np.allclose(cylinder_points(stage, 200)[0, 0].mean(axis=0)[0], 11.0 - L / 2 * np.cos(0.8), atol=1e-4)
    turn = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Impeller")).GetOrderedXformOps()[1]
    assert turn.GetAttr().GetTimeSamples() == [0, 100, 200] and turn.Get(200) == pytest.approx(np.degrees(3.0))
    plane = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Slices/y_15_5"))
    assert plane.GetDisplayColorPrimvar().GetAttr().GetTimeSamples() == [0, 100, 200]


def test_stage_check_names_what_is_missing(tmp_path):
    path = tmp_path / "run.usd"
    write_run(path)
    with pytest.raises(StageError, match="ends before step 300"):
        UsdWriter.check(path, 300)
    (tmp_path / "run.d" / "000000.usd").unlink()
    with pytest.raises(StageError, match="000000.usd is missing"):
        UsdWriter.check(path, 200)
