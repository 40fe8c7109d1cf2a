"""The slab decomposition's geometry (no MPI needed): who owns which planes, which ghost planes
copy whom, the limit on the number of processes that `check` and `run` refuse past; and one
process needs no mpi4py."""

import sys

import pytest

from warpfib.cli import main
from warpfib.parallel import LAUNCHER_SIZE
from warpfib.parallel.slab import neighbours, slab_block, split

BOX = "[domain]\nsize = [4, 4, 9]\n[fluid]\ntau = 0.8\n[run]\nsteps = 10\n"


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("nz, ranks", [(8, 2), (9, 4), (16, 3), (6, 3)])
def test_slabs_own_every_plane_once_and_ghosts_copy_the_neighbours_planes(nz, ranks, periodic):
    shape, faces = (5, 4, nz), (False, True, periodic)
    blocks = [slab_block(shape, faces, ranks, r) for r in range(ranks)]
    owned = [z for b in blocks for z in range(*b.own)]
    assert owned == list(range(nz))  # every plane once, in rank order
    for r, b in enumerate(blocks):
        below, above = neighbours(r, ranks, periodic)
        planes = b.global_planes()
        assert planes[b.first : b.last] == list(range(*b.own))
        if below is None:
            assert b.first == 0 and b.own[0] == 0  # a wall face: no ghost plane
        else:
            assert b.first == 1 and planes[0] == blocks[below].own[1] - 1
        if above is None:
            assert b.last == b.planes and b.own[1] == nz
        else:
            assert b.last == b.planes - 1 and planes[-1] == blocks[above].own[0]
        assert len(set(planes)) == len(planes)  # no plane held twice


def test_split_is_as_even_as_the_planes_allow():
    assert split(10, 4) == [(0, 2), (2, 5), (5, 7), (7, 10)]


def test_check_refuses_more_processes_than_slabs_of_two_planes(tmp_path, capsys):
    scene = tmp_path / "box.toml"
    scene.write_text(BOX)
    assert main(["check", str(scene), "--processes", "4"]) == 0
    capsys.readouterr()
    assert main(["check", str(scene), "--processes", "5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"warpfib: {scene}: processes = 5 is not allowed for nz = 9 planes: each slab needs at least 2 "
        "planes, so use 1..4 processes"
    ]


def test_one_process_needs_no_mpi4py_and_a_launch_without_it_says_what_to_install(tmp_path, capsys, monkeypatch):
    for name in [n for n in sys.modules if n.split(".")[0] == "mpi4py" or n.startswith("warpfib.parallel.")]:
        if name != "warpfib.parallel.slab":
            monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "mpi4py", None)  # importing it fails
    for name in LAUNCHER_SIZE:
        monkeypatch.delenv(name, raising=False)
    scene = tmp_path / "box.toml"
    scene.write_text(BOX)
    assert main(["run", str(scene), "--out", str(tmp_path / "alone"), "--quiet", "--device", "cpu"]) == 0
    assert "mpi4py" not in [n.split(".")[0] for n in sys.modules if sys.modules[n] is not None]
    capsys.readouterr()
    monkeypatch.setenv("PMI_SIZE", "2")  # as mpiexec -n 2 sets it
    assert main(["run", str(scene), "--out", str(tmp_path / "launched"), "--quiet", "--device", "cpu"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        "warpfib: 2 processes were started, which needs mpi4py and an MPI: pip install 'warpfib[mpi]' ("
    )
    assert not (tmp_path / "launched").exists()
