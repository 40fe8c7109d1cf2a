"""The bending strain at the fiber joints (warpfib/fiber.py, `joint_strain`): a cantilever's clamp
against M d/(2 EI), far-bent cantilevers against the moments of their loads, a rod bent into a
circular arc and into a helix against their geometry, the rod against the linear beam at small
loads, and the strain in a run's series and plots."""

import re
from pathlib import Path

import h5py
import numpy as np
import pytest
from fibers import EI, LENGTH, drive, fibers, set_state
from rundirs import TINY, series

from warpfib.beam import BeamOperator
from warpfib.fiber import STRAIN_PERCENTILES, LinearBeamModel
from warpfib.plot import plot_run
from warpfib.run import run
from warpfib.scene import Scene

DIAMETER = 0.05  # fibers()'s


def cantilever_strain(model, n_s, q, steps):
    """Joint strains (n_s + 1,) of a cantilever under q per length after `steps` steps, its row."""
    force = np.zeros((1, n_s, 3))
    force[0, :, 1] = q * LENGTH / n_s
    drive(model, force, steps)
    return model.joint_strain()[0], model.observables()


def test_cantilever_clamp_strain_is_the_clamp_moment(device):
    """Uniform load q, ql^3/EI = 1e-2, n_s = 20: the strain at joint j (x = j h from the clamp) is
    M(x) d/(2 EI), M = q (l - x)^2/2, so q l^2 d/(4 EI) at the clamp, the largest, joint 0.
    The rod (at rest after 800 steps) holds it at every joint to 1e-5: its joint moments sum the
    loads beyond exactly, the rest is the nonlinearity (the tip slope ql^3/(6 EI) squared,
    3e-6). The paper beam holds it at the inner joints to 1e-6 (float32 loads); its clamp
    condition sits at the first node, half a segment out, and its clamp joint reads that node's
    curvature, M(h/2) - q h^2/8 = (1 - h/l) q l^2/2: low by one segment's share h/l, which the
    test asserts at n_s = 10, 20, 40 (first order in h)."""
    q, h = 1e-2, LENGTH / 20
    x = np.arange(21) * h
    expected = q * (LENGTH - x) ** 2 / 2 * DIAMETER / (2 * EI)
    rod = fibers(1, 20, clamped=True, mass=137.0, device=device)
    strain, row = cantilever_strain(rod, 20, q, 800)
    print(f"rod clamp strain at n_s = 20: {strain[0] / expected[0]:.8f} of M d/(2 EI)")
    np.testing.assert_allclose(strain, expected, rtol=1e-5, atol=0)
    assert row["bending_strain_joint"][0] == 0 and row["bending_strain_max"][0] == strain[0]
    np.testing.assert_array_equal(row["bending_strain_percentiles"], np.full(len(STRAIN_PERCENTILES), strain[0]))
    for n_s in (10, 20, 40):
        h = LENGTH / n_s
        x = np.arange(n_s + 1) * h
        expected = q * (LENGTH - x) ** 2 / 2 * DIAMETER / (2 * EI)
        beam = fibers(1, n_s, clamped=True, mass=1.0, model=LinearBeamModel, paper=True, device=device)
        strain, row = cantilever_strain(beam, n_s, q, 1)
        clamp = strain[0] / expected[0]
        print(f"paper beam clamp strain at n_s = {n_s}: {clamp:.6f} of M d/(2 EI) (1 - h/l = {1 - h / LENGTH:g})")
        assert clamp == pytest.approx(1 - h / LENGTH, abs=1e-6)
        np.testing.assert_allclose(strain[1:], expected[1:], rtol=1e-6, atol=1e-6 * expected[0])
        assert row["bending_strain_joint"][0] == 0


def test_rod_joint_strain_is_the_moment_of_the_loads_beyond_it_at_large_deflection(device):
    """Cantilevers at rest far past small deflections, ql^3/EI = 10 (uniform) and Pl^2/EI = 10 (on
    the last segment), n_s = 20: at every joint j the strain is M_j d/(2 EI) with M_j the moment
    about the joint, in the bent shape, of the dead loads beyond it, sum_{i >= j} f_i (x_i - x_j)
    (x along the clamped axis: segment centres x_i, the joint x_j), to 1e-10 (measured 2e-12): the
    rod's statics, its joint angles the geometric ones of the planar bend. The
    arms shorten as the rod bends: the clamp holds 0.748 and 0.444 of the straight-arm moments
    q l^2/2 and P l."""
    n_s = 20
    h = LENGTH / n_s
    loads = np.zeros((2, n_s))
    loads[0] = 10.0 * h
    loads[1, -1] = 10.0
    force = np.zeros((2, n_s, 3))
    force[..., 1] = loads
    rod = fibers(2, n_s, clamped=True, mass=137.0, device=device)
    drive(rod, force, 800)
    edges = rod.edges()
    centres = 0.5 * (edges[:, 1:, 0] + edges[:, :-1, 0])
    f = loads.astype(np.float32).astype(np.float64)  # what the device took
    moment = np.array([[f[b, j:] @ (centres[b, j:] - edges[b, j, 0]) for j in range(n_s)] for b in range(2)])
    strain = rod.joint_strain(edges)
    assert np.all(edges[:, -1, 0] + 0.5 * LENGTH < 0.7 * LENGTH)  # bent far: the tips 0.66 l and 0.45 l out
    error = np.abs(strain[:, :n_s] / (moment * DIAMETER / (2 * EI)) - 1).max()
    straight = strain[:, 0] * 2 * EI / DIAMETER / [10.0 * LENGTH**2 / 2, 10.0 * LENGTH]
    tips = (edges[:, -1, 0] + 0.5 * LENGTH).round(2)
    print(
        f"rod joint strain vs the moment of the loads beyond: {error:.1e}; clamp {straight.round(3)} of q l^2/2, P l; tips {tips} l out"
    )
    assert error < 1e-10
    assert np.all(strain[:, -1] == 0)


def circumcentre(a, b, c):
    """The centre of the circle through three points of a plane."""
    ab, ac = b - a, c - a
    rhs = 0.5 * np.array([ab @ ab, ac @ ac])
    return a + np.linalg.solve(np.stack([ab, ac]), rhs)


@pytest.mark.parametrize("clamped", [True, False], ids=["clamped", "free"])
@pytest.mark.parametrize("turn", [1e-3, 0.15])
def test_rod_bent_into_a_circular_arc_has_the_arcs_strain_at_every_joint(device, clamped, turn):
    """Every joint turned by theta, in a plane tilted by 0.7 rad about x1 (n_s = 20; theta = 0.15
    turns the last segment of the clamped rod by 2.9 rad): the edges lie on a circle (to 1e-12 of
    l), and each joint's strain is d/(2R) with R = h/theta, the radius of the arc that turns by
    theta per segment length h, to 1e-12; the circle through the edges, R_c = h/(2 sin(theta/2)),
    is larger by theta^2/24 (the chords' shortening): the test asserts 0 ... theta^2/20. Free ends: 0."""
    n_s, h, tilt = 20, LENGTH / 20, 0.7
    side = np.array([np.cos(tilt), np.sin(tilt)])
    first = 0.5 if clamped else 0.5 - n_s / 2  # the clamped rod leaves the clamp along e1
    rod = fibers(1, n_s, clamped=clamped, mass=1.0, device=device)
    set_state(rod, angle=((np.arange(n_s) + first) * turn)[:, None] * side)
    edges = rod.edges()[0]
    radius = h / (2 * np.sin(turn / 2))
    plane = np.stack([edges[:, 0], edges[:, 1:] @ side], axis=-1)
    centre = circumcentre(plane[0], plane[n_s // 2], plane[-1])
    np.testing.assert_allclose(np.linalg.norm(plane - centre, axis=-1), radius, rtol=0, atol=1e-12 * LENGTH)
    np.testing.assert_allclose(edges[:, 1:] @ [-side[1], side[0]], 0.0, atol=1e-15)  # in the plane
    strain = rod.joint_strain()[0]
    arc = DIAMETER * turn / (2 * h)
    joints = slice(0 if clamped else 1, n_s)
    np.testing.assert_allclose(strain[joints], arc, rtol=1e-12)
    assert strain[-1] == 0 and (clamped or strain[0] == 0)
    circle = strain[joints] * 2 * radius / DIAMETER
    assert np.all((circle > 1) & (circle - 1 < turn**2 / 20)), circle


def test_rod_helix_joint_strain_is_the_angle_between_its_tangents(device):
    """psi_s = a (cos(w s), sin(w s)): every tangent at a = 0.4 rad from e1, its direction turning
    by w = 0.3 rad from segment to segment, so neighbouring segments make the angle
    arccos(cos^2 a + sin^2 a cos w) (0.1165 rad, not |psi_s - psi_{s-1}| = 0.1196): each inner
    joint's strain is that angle times d/(2h), to 1e-12 (free rod, n_s = 12)."""
    n_s, a, w = 12, 0.4, 0.3
    rod = fibers(1, n_s, clamped=False, mass=1.0, device=device)
    s = np.arange(n_s)
    set_state(rod, angle=a * np.stack([np.cos(w * s), np.sin(w * s)], axis=-1))
    angle = np.arccos(np.cos(a) ** 2 + np.sin(a) ** 2 * np.cos(w))
    strain = rod.joint_strain()[0]
    np.testing.assert_allclose(strain[1:-1], angle * DIAMETER / (2 * LENGTH / n_s), rtol=1e-12)
    assert abs(angle - 2 * a * np.sin(w / 2)) > 1e-3  # the test tells the two apart


def test_rod_and_linear_beam_strains_agree_at_small_deflection(device):
    """Small loads (ql^3/EI = 1e-4, n_s = 20), a free rod under a balanced load (no sum, no first
    moment) and a clamped one under a uniform load: the rod's inner joint strains are the
    linear beam's to 1e-8 of the largest, the size of the rod's nonlinear terms, (ql^3/EI)^2
    (measured 5e-13 free, 9e-11 clamped): linearised, the free rod's edges are the beam's but
    for a rigid turn, which no strain sees, and both cantilevers hold M(x_j) d/(2 EI) at the
    inner joints. The clamped rod's clamp joint is the beam's over 1 - h/l (the beam's clamp
    joint: test_cantilever_clamp_strain_is_the_clamp_moment); free ends carry none."""
    n_s, scale = 20, 1e-4
    h = LENGTH / n_s
    x = BeamOperator(n_s, LENGTH).nodes
    balanced = np.stack([np.cos(2 * np.pi * x), np.sin(2 * np.pi * x)], axis=-1)
    balanced -= x[:, None] * (x @ balanced) / (x @ x)
    uniform = np.ones((n_s, 2)) * [1.0, 0.5]
    for clamped, load in ((False, balanced), (True, uniform)):
        force = np.zeros((1, n_s, 3))
        force[0, :, 1:] = scale * load * h
        rod = fibers(1, n_s, clamped=clamped, mass=137.0, device=device)
        beam = fibers(1, n_s, clamped=clamped, mass=1.0, model=LinearBeamModel, paper=True, device=device)
        drive(rod, force, 600)
        drive(beam, force, 1)
        rod_strain, beam_strain = rod.joint_strain()[0], beam.joint_strain()[0]
        inner = slice(1, n_s)
        difference = np.abs(rod_strain - beam_strain)[inner].max() / beam_strain.max()
        print(
            f"{'clamped' if clamped else 'free'} rod vs linear beam, inner joint strains: {difference:.2e} of the largest"
        )
        assert difference < 1e-8
        assert rod_strain[-1] == beam_strain[-1] == 0
        if clamped:
            assert beam_strain[0] / rod_strain[0] == pytest.approx(1 - h / LENGTH, abs=1e-8)
        else:
            assert rod_strain[0] == beam_strain[0] == 0


def tiny_run(folder: Path, rigid: bool) -> Path:
    """TINY's cylinder settling 60 steps, flexible (sigma = 0.5, 4 segments) or rigid, outputs every 20."""
    text = (
        TINY.replace("steps = 6000", "steps = 60")
        .replace("interval = 5", "interval = 20")
        .replace("checkpoint = 10", "checkpoint = 0")
    )
    if not rigid:
        text = text.replace("gamma = 1.25\n", "gamma = 1.25\nrigid = false\nsegments = 4\n")
        text = text.replace("Ar = 4.15\n", "Ar = 4.15\nsigma = 0.5\n")
    out = folder / ("rigid" if rigid else "flexible")
    run(Scene.from_text(text, name="tiny"), "cpu", out, progress=False)
    return out


def test_series_and_plot_hold_the_strain_of_flexible_runs_only(tmp_path, capsys):
    """A flexible run's series has the strain keys with their units from its first row (the
    straight start: 0), then a strain that grows as the fiber bends most at its middle joint
    (2 of 4) while it settles; the percentiles' last is the largest fiber's; the run's result
    lines end with it and `warpfib plot` draws it. A rigid run has none of it."""
    out = tiny_run(tmp_path, rigid=False)
    printed = re.search(r"step 60: largest joint bending strain kappa d/2 ([\d.e+-]+)", capsys.readouterr().out)
    rows = series(out)
    assert list(rows["step"]) == [0, 20, 40, 60]
    largest = rows["bending_strain_max"][:, 0]
    assert largest[0] == 0 and np.all(np.diff(largest) > 0), largest
    assert list(rows["bending_strain_joint"][1:, 0]) == [2, 2, 2]
    np.testing.assert_array_equal(rows["bending_strain_percentiles"][:, -1], largest)
    assert float(printed.group(1)) == pytest.approx(largest[-1], rel=1e-3)
    with h5py.File(out / "series.h5") as f:
        assert "strain" in f["series/bending_strain_max"].attrs["units"]
    assert out / "plots" / "bending_strain.png" in plot_run(out)
    rigid = tiny_run(tmp_path, rigid=True)
    assert not any(name.startswith("bending_strain") for name in series(rigid))
    assert all(path.name != "bending_strain.png" for path in plot_run(rigid))
