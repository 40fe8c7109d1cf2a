"""The lattice over two processes (two z slabs) is the lattice of one, bit for bit.

Each case runs `mpiexec -n 2 warpfib run` (on the CPU, or both processes on cuda:0) and compares
its run directory (checkpoint with the whole grid's populations, series) with a run in this
process on the same device: a walled box whose z
walls and an x wall move (the slabs' faces meet a moving wall's corner links), and a periodic
z channel in fp16 held at a flow rate (the flow rate is a sum over both slabs).
"""

from mpijobs import warpfib_mpi
from rundirs import assert_same_run

from warpfib.run import run
from warpfib.scene import Scene

WALLED = """
[domain]
size = [6, 5, 8]
faces = { x = "wall", y = "periodic", z = "wall" }
wall_velocity = { "z+" = [0.05, 0.02, 0.0], "z-" = [-0.01, 0.0, 0.0], "x-" = [0.0, 0.03, -0.02] }
[fluid]
tau = 0.7
[output]
interval = 50
[run]
steps = 200
"""

PERIODIC = """
[domain]
size = [5, 6, 8]
faces = { x = "wall", y = "wall", z = "periodic" }
[fluid]
tau = 0.8
storage = "fp16"
[flow]
superficial_velocity = 0.01
axis = "z"
[output]
interval = 50
[run]
steps = 200
"""


def _two_against_one(text: str, device, tmp_path):
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(text)
    run(Scene.load(scene_file), device, tmp_path / "one", progress=False)
    warpfib_mpi(2, "run", scene_file, "--out", tmp_path / "two", "--device", device, "--quiet")
    assert_same_run(tmp_path / "one", tmp_path / "two")


def test_walled_box_with_moving_walls_on_two_processes_is_bit_identical(device, tmp_path):
    _two_against_one(WALLED, device, tmp_path)


def test_periodic_channel_at_a_flow_rate_on_two_processes_is_bit_identical(device, tmp_path):
    _two_against_one(PERIODIC, device, tmp_path)
