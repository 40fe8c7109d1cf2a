"""Particles over two processes: every body on both, the slabs' loads summed, bit for bit.

A settling cylinder whose markers straddle the slab face (z = 8 of 16), rigid, bending and
breaking, and a contact bed of
three d = 6 cylinders stacked across the face (z = 12 of 24) with the lowest on the floor:
hundreds of marker pairs and wall contacts from the first steps, pairs on both sides of the
face. Each runs under `mpiexec -n 2 warpfib run` (on the CPU, or both processes on cuda:0)
against a run in this process on the same device; the bed's checkpoint at 2 processes resumes at
1, and one at 1 resumes at 2, to the same run.
"""

import pytest
from mpijobs import warpfib_mpi
from rundirs import TINY, assert_same_run, series

from warpfib.run import resume, run
from warpfib.scene import Scene

SETTLING = TINY.replace("position = [8.0, 5.0, 10.0]", "position = [8.0, 5.0, 8.6]").replace(
    "steps = 6000", "steps = 60"
)
# the same cylinder bending (the rod model, on every process from the summed segment loads)
FLEXIBLE = SETTLING.replace("Ar = 4.15", "Ar = 4.15\nsigma = 2").replace(
    "gamma = 1.25", "gamma = 1.25\nrigid = false\nsegments = 6"
)
# the same rod breaking (twice, at steps 30 and 31: the split on every process alike)
BREAKING = FLEXIBLE.replace("segments = 6", "segments = 6\nbreak_strain = 2e-3")

BED = """
[domain]
size = [18, 9, 24]
[fluid]
tau = 0.8
[gravity]
g = [0.0, 0.0, -0.002]
[particles]
shape = "cylinder"
diameter = 6
aspect = 2
gamma = 1.5
[[particles.list]]
position = [9.0, 4.5, 3.5]
axis = [1.0, 0.0, 0.0]
[[particles.list]]
position = [9.0, 4.5, 9.7]
axis = [1.0, 0.0, 0.0]
[[particles.list]]
position = [9.5, 4.4, 15.9]
axis = [1.0, 0.05, 0.0]
[output]
interval = 20
[run]
steps = 60
"""


def _scene_file(folder, text):
    path = folder / "scene.toml"
    path.write_text(text)
    return path


_BEDS = {}


def _bed(device, tmp_path_factory):
    """The bed's scene file and its run in this process on `device` (made once a device)."""
    if device not in _BEDS:
        folder = tmp_path_factory.mktemp("bed")
        path = _scene_file(folder, BED)
        run(Scene.load(path), device, folder / "one", progress=False)
        _BEDS[device] = path, folder / "one"
    return _BEDS[device]


@pytest.mark.parametrize("text", [SETTLING, FLEXIBLE, BREAKING], ids=["rigid", "flexible", "breaking"])
def test_settling_cylinder_across_the_slab_face_on_two_processes_is_bit_identical(device, tmp_path, text):
    path = _scene_file(tmp_path, text)
    run(Scene.load(path), device, tmp_path / "one", progress=False)
    warpfib_mpi(2, "run", path, "--out", tmp_path / "two", "--device", device, "--quiet")
    assert_same_run(tmp_path / "one", tmp_path / "two")
    if text is FLEXIBLE:
        assert series(tmp_path / "one")["delta_w_magnitude"][-1].max() > 1e-3  # it did bend (0.012)
    if text is BREAKING:
        assert series(tmp_path / "one")["breaks"][-1] == 2


def test_contact_bed_across_the_slab_face_on_two_processes_is_bit_identical(device, tmp_path, tmp_path_factory):
    path, one = _bed(device, tmp_path_factory)
    warpfib_mpi(2, "run", path, "--out", tmp_path / "two", "--device", device, "--quiet")
    assert_same_run(one, tmp_path / "two")
    rows = series(one)
    assert rows["contact_pairs"][1:].min() > 100 and rows["wall_contacts"][1:].min() > 100  # contacts did act


def test_checkpoint_of_two_processes_resumes_on_one(device, tmp_path, tmp_path_factory):
    path, one = _bed(device, tmp_path_factory)
    warpfib_mpi(2, "run", path, "--out", tmp_path / "split", "--device", device, "--quiet", "--steps", 40)
    resume(tmp_path / "split", steps=60, progress=False)
    assert_same_run(one, tmp_path / "split")


def test_checkpoint_of_one_process_resumes_on_two(device, tmp_path, tmp_path_factory):
    path, one = _bed(device, tmp_path_factory)
    run(Scene.load(path), device, tmp_path / "split", steps=40, progress=False)
    warpfib_mpi(2, "resume", tmp_path / "split", "--quiet", "--steps", 60)
    assert_same_run(one, tmp_path / "split")
