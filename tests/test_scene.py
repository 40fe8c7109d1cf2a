"""Scenes: the shipped ones load with the paper's numbers, each bad input gets one clear
message naming its key, random placement is non-overlapping, `warpfib check` exit codes."""

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import pytest

from warpfib import stability, units
from warpfib.cli import main
from warpfib.scene import Domain, Particles, Scene, SceneError
from warpfib.scene.checks import WARNINGS
from warpfib.scene.placement import Geometry, body_x, random_quaternions

SCENES = Path(__file__).resolve().parents[1] / "scenes"

# Two horizontal cylinders (d = 4, l = 12) 4 cells apart in a 24 x 12 x 24 closed box.
BASE = """
[domain]
size = [24, 12, 24]
faces = { x = "wall", y = "wall", z = "wall" }

[fluid]
tau = 0.8

[groups]
Ar = 4.15

[particles]
shape = "cylinder"
diameter = 4
aspect = 3
gamma = 1.25

[[particles.list]]
position = [12.0, 6.0, 8.0]
axis = [1.0, 0.0, 0.0]

[[particles.list]]
position = [12.0, 6.0, 16.0]
axis = [1.0, 0.0, 0.0]

[run]
steps = 10
"""

# One random-placement particles section, replacing BASE's from [particles] to [run].
RANDOM = """
[particles]
shape = "cylinder"
diameter = 4
aspect = 3
gamma = 1.25
count = {count}
seed = {seed}

[run]
"""


def edit(text, old, new):
    assert old in text, old
    return text.replace(old, new)


def with_random(count, seed=0, size="[40, 30, 40]"):
    """BASE with `count` randomly placed particles in a domain of `size` cells."""
    head, tail = edit(BASE, "[24, 12, 24]", size).split("[particles]")
    return head + RANDOM.format(count=count, seed=seed) + tail.split("[run]")[1]


def test_settling_rigid_is_the_papers_box():
    scene = Scene.load(SCENES / "settling_rigid.toml")
    derived = scene.derived()
    assert derived["cells"] == (96, 96, 144)  # 8d x 8d x 12d at d = 12
    assert scene.lattice_config().walls == ("x-", "x+", "y-", "y+", "z-", "z+")
    assert scene.lattice_config().force_field
    nu = units.viscosity(scene.fluid.tau)
    assert scene.gravity == pytest.approx((0.0, 0.0, -4.15 * nu**2 / (0.25 * 12**3)))
    assert derived["archimedes"] == pytest.approx(4.15)
    assert derived["gamma"] == 1.25
    p = scene.particles
    assert p.count == 1 and p.rigid and p.shape == "cylinder"
    assert p.length == 48.0
    np.testing.assert_allclose(p.positions, [[48.0, 48.0, 144.0 - 18.0]])
    np.testing.assert_allclose(p.axes, [[1.0, 0.0, 0.0]], atol=1e-12)
    assert p.volume == pytest.approx(math.pi * 144 * 48 / 4)
    assert p.mass == pytest.approx(1.25 * p.volume)
    assert derived["solids_fraction"] == pytest.approx(p.volume / (96 * 96 * 144))
    assert derived["mach"] < 0.02
    assert scene.warnings() == []
    assert scene.text == (SCENES / "settling_rigid.toml").read_text()


def test_ci_settling_is_tiny_and_clean():
    scene = Scene.load(SCENES / "ci_settling.toml")
    assert scene.particles.diameter == 6.0
    assert scene.derived()["cell_count"] < 30_000
    assert scene.derived()["archimedes"] == pytest.approx(4.15)
    assert scene.warnings() == []


def test_scene_is_frozen():
    scene = Scene.from_text(BASE)
    with pytest.raises(dataclasses.FrozenInstanceError):
        scene.steps = 5
    with pytest.raises(ValueError):
        scene.particles.positions[0, 0] = 1.0


def test_size_d_counts_particle_diameters():
    scene = Scene.from_text(edit(BASE, "size = [24, 12, 24]", "size_d = [6, 3, 6]"))
    assert scene.domain.shape == (24, 12, 24)


def test_sigma_sets_the_bending_stiffness():
    text = edit(BASE, "Ar = 4.15", "Ar = 4.15\nsigma = 5.0")
    scene = Scene.from_text(edit(text, "gamma = 1.25", "gamma = 1.25\nrigid = false"))
    g = -scene.gravity[2]
    assert scene.particles.bending_stiffness == pytest.approx(5.0 * 0.25 * g * 4**5)
    assert scene.particles.segments == 6  # default 20, capped so that each l/n_s = 12/6 is 2 cells
    assert scene.derived()["sigma"] == pytest.approx(5.0)


@pytest.mark.parametrize("sigma", [7.0, 50.0])  # two whose round trip through EI is not exact
def test_the_given_sigma_is_what_the_scene_reports(sigma):
    """groups.sigma travels beside the EI it sets: Scene.derived and the stability map's
    coordinates report it as given, not as EI converted back (off by an ulp for these)."""
    text = edit(BASE, "Ar = 4.15", f"Ar = 4.15\nsigma = {sigma!r}")
    scene = Scene.from_text(edit(text, "gamma = 1.25", "gamma = 1.25\nrigid = false"))
    p, g = scene.particles, -scene.gravity[2]
    assert units.sigma(p.bending_stiffness, p.gamma, g, p.diameter) != sigma  # the round trip the scene avoids
    assert p.sigma == scene.derived()["sigma"] == stability.coordinates(scene)["sigma"] == sigma
    assert p.chi is None and "chi" not in scene.derived()


def test_the_given_bending_stiffness_sets_sigma_and_chi_once():
    """EI given: sigma under gravity and chi in a [flow] are computed from it (warpfib.units);
    groups.chi given: it is reported as given."""
    text = edit(BASE, "gamma = 1.25", "gamma = 1.25\nrigid = false\nbending_stiffness = 300.0")
    scene = Scene.from_text(text)
    p, g = scene.particles, -scene.gravity[2]
    assert p.sigma == units.sigma(300.0, 1.25, g, 4.0) and p.chi is None
    channel = Path(__file__).resolve().parents[1] / "scenes" / "ci_microchannel.toml"
    flow = Scene.from_text(channel.read_text().replace("chi = 1e-3 ", "chi = 0.0007 "))
    q, u = flow.particles, flow.flow.superficial_velocity
    assert q.chi == flow.derived()["chi"] == 0.0007
    assert q.bending_stiffness == units.chi(0.0007, flow.fluid.viscosity, u, q.length, q.diameter)


def test_segments_shorter_than_two_cells_are_refused():
    text = edit(BASE, "Ar = 4.15", "Ar = 4.15\nsigma = 5.0")
    text = edit(text, "gamma = 1.25", "gamma = 1.25\nrigid = false\nsegments = 8")
    with pytest.raises(SceneError, match=r"particles.segments = 8 makes segments 1.5 cells long .* at most 6"):
        Scene.from_text(text)


def test_si_units_convert_gravity():
    text = edit(BASE, "[groups]\nAr = 4.15", "[units]\nviscosity = 1e-6\ndensity = 1000.0\ndiameter = 4e-4\n")
    scene = Scene.from_text(text + "\n[gravity]\ng_si = [0.0, 0.0, -9.81]\n")
    dx, dt = 1e-4, 0.1 * 1e-8 / 1e-6  # 0.4 mm over 4 cells; tau = 0.8
    assert scene.derived()["dx_m"] == pytest.approx(dx)
    assert scene.derived()["dt_s"] == pytest.approx(dt)
    assert scene.gravity == pytest.approx((0.0, 0.0, -9.81 * dt**2 / dx))
    # water and a 0.4 mm particle 25 % heavier: Ar = 0.25 * 9.81 * (4e-4)^3 / 1e-12
    assert scene.derived()["archimedes"] == pytest.approx(0.25 * 9.81 * 64e-12 / 1e-12)


BAD_SCENES = {
    "unknown key": (
        ("diameter = 4", "diamter = 4"),
        ["unknown key particles.diamter", "allowed keys in [particles]", "diameter"],
    ),
    "unknown section": (("[run]", "[runs]"), ["unknown section [runs]", "[run]"]),
    "negative size": (("size = [24, 12, 24]", "size = [24, -12, 24]"), ["domain.size = [24, -12, 24]", "positive"]),
    "zero diameter": (("diameter = 4", "diameter = 0"), ["particles.diameter = 0 is not allowed", ">= 1"]),
    "negative aspect": (("aspect = 3", "aspect = -3"), ["particles.aspect = -3 is not allowed", "> 0"]),
    "grid dimension below 3": (
        ("size = [24, 12, 24]", "size = [24, 2, 24]"),
        ["domain.size = [24, 2, 24]", "at least 3"],
    ),
    "size is not whole cells": (("size = [24, 12, 24]", "size_d = [6, 3.1, 6]"), ["domain.size_d", "whole cells"]),
    "size given twice": (
        ("size = [24, 12, 24]", "size = [24, 12, 24]\nsize_d = [6, 3, 6]"),
        ["exactly one of domain.size", "domain.size_d"],
    ),
    "particle outside": (
        ("[12.0, 6.0, 16.0]", "[12.0, 6.0, 23.0]"),
        ["particles.list[1].position = [12, 6, 23] is not allowed", "inside the domain", "z = 21..25"],
    ),
    "particles overlap": (
        ("[12.0, 6.0, 16.0]", "[12.0, 6.0, 11.0]"),
        ["particles.list[0] and particles.list[1] overlap", "3 cells apart", "particles.diameter = 4"],
    ),
    "stiffness on a rigid body": (
        ("Ar = 4.15", "Ar = 4.15\nsigma = 5.0"),
        ["groups.sigma given but particles.rigid = true"],
    ),
    "EI on a rigid body": (
        ("gamma = 1.25", "gamma = 1.25\nbending_stiffness = 100.0"),
        ["particles.bending_stiffness given but particles.rigid = true"],
    ),
    "flexible without stiffness": (
        ("gamma = 1.25", "gamma = 1.25\nrigid = false"),
        ["particles.rigid = false needs exactly one of groups.sigma or particles.bending_stiffness"],
    ),
    "tau at one half": (("tau = 0.8", "tau = 0.5"), ["fluid.tau = 0.5 is not allowed", "> 0.5"]),
    "face kind": (('x = "wall"', 'x = "slip"'), ['domain.faces.x = "slip" is not allowed', '"wall", "periodic"']),
    "collision": (("tau = 0.8", 'tau = 0.8\ncollision = "mrt"'), ['fluid.collision = "mrt"', '"bgk", "trt"']),
    "marker spacing": (
        ("[run]", "[forcing]\nmarker_spacing = 3.0\n\n[run]"),
        ["forcing.marker_spacing = 3 is not allowed", "0.2 to 2"],
    ),
    "aspect on a sphere": (('shape = "cylinder"', 'shape = "sphere"'), ["particles.aspect is for cylinders"]),
    "gravity twice": (("[run]", "[gravity]\ng = [0.0, 0.0, -1e-5]\n\n[run]"), ["gravity.g and groups.Ar"]),
    "Ar for a neutrally buoyant particle": (("gamma = 1.25", "gamma = 1.0"), ["groups.Ar needs particles.gamma > 1"]),
    "steps missing": (("steps = 10", ""), ["run.steps is missing"]),
    "steps not a number": (("steps = 10", 'steps = "ten"'), ['run.steps = "ten" is not allowed', "whole number"]),
    "orientation and axis": (
        ("axis = [1.0, 0.0, 0.0]\n\n[run]", "axis = [1.0, 0.0, 0.0]\norientation = [0.0, 0.0, 0.0, 1.0]\n\n[run]"),
        ["particles.list[1].orientation or particles.list[1].axis, not both"],
    ),
    "quaternion not unit": (
        ("axis = [1.0, 0.0, 0.0]\n\n[run]", "orientation = [0.0, 0.0, 0.0, 2.0]\n\n[run]"),
        ["particles.list[1].orientation = [0, 0, 0, 2] is not allowed", "unit quaternion"],
    ),
    "SI gravity without a scale": (("Ar = 4.15", "[gravity]\ng_si = [0.0, 0.0, -9.81]"), ["gravity.g_si", "[units]"]),
    "not TOML": (("steps = 10", "steps = = 10"), ["not valid TOML"]),
}


@pytest.mark.parametrize("case", BAD_SCENES)
def test_bad_scene_gives_one_clear_message(case):
    (old, new), fragments = BAD_SCENES[case]
    with pytest.raises(SceneError) as err:
        Scene.from_text(edit(BASE, old, new))
    for fragment in fragments:
        assert fragment in str(err.value)


def sampled_gaps(particles, domain):
    """Smallest surface gap of each pair, between points sampled along the axes (nearest
    periodic image): a check independent of the placement code."""
    box, periodic = np.array(domain.shape, dtype=float), domain.periodic
    s = np.linspace(-0.5, 0.5, 41)[:, None, None] * particles.length
    points = particles.positions + s * particles.axes  # (41, n, 3)
    gaps = []
    for i in range(particles.count - 1):
        delta = points[None, :, i + 1 :] - points[:, i, None, None]
        delta -= periodic * box * np.round(delta / box)
        gaps += list(np.linalg.norm(delta, axis=-1).min(axis=(0, 1)) - particles.diameter)
    return np.array(gaps)


def test_random_placement_is_inside_and_non_overlapping():
    scene = Scene.from_text(with_random(30, seed=3))
    p, box = scene.particles, np.array(scene.domain.shape, dtype=float)
    assert p.count == 30
    np.testing.assert_allclose(np.linalg.norm(p.quaternions, axis=1), 1.0)
    # The end-cap rims are the extreme points of a cylinder: all one cell clear of the walls.
    axes = p.axes
    e1 = np.cross(axes, [0.3, 0.5, 0.8])
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(axes, e1)
    phi = np.linspace(0.0, 2.0 * np.pi, 64)[:, None, None]
    rim = 0.5 * p.diameter * (np.cos(phi) * e1 + np.sin(phi) * e2)
    caps = np.concatenate([p.positions + sign * 0.5 * p.length * axes + rim for sign in (-1.0, 1.0)])
    assert caps.min() >= 1.0 - 1e-9 and (box - caps).min() >= 1.0 - 1e-9
    assert sampled_gaps(p, scene.domain).min() >= 1.0 - 1e-9  # one cell between the capsules
    assert scene.warnings() == []


def test_random_placement_follows_the_seed():
    first, again, other = (Scene.from_text(with_random(5, seed)).particles.positions for seed in (1, 1, 2))
    np.testing.assert_array_equal(first, again)
    assert not np.allclose(first, other)


def test_random_placement_wraps_periodic_axes():
    # l = 12 in a periodic x of 16 cells: most cylinders reach across the periodic faces.
    scene = Scene.from_text(edit(with_random(8, seed=4, size="[16, 30, 30]"), 'x = "wall"', 'x = "periodic"'))
    p = scene.particles
    x, reach = p.positions[:, 0], 0.5 * p.length * np.abs(p.axes[:, 0])
    assert x.min() >= 0.0 and x.max() < 16.0
    assert np.any((x - reach < 0.0) | (x + reach > 16.0))  # some do reach across
    assert sampled_gaps(p, scene.domain).min() >= 1.0 - 1e-9
    assert scene.warnings() == []
    assert scene.lattice_config().periodic == (True, False, False)


def test_listed_particle_longer_than_a_periodic_axis_is_an_error():
    text = edit(edit(BASE, 'x = "wall"', 'x = "periodic"'), "size = [24, 12, 24]", "size = [12, 12, 24]")
    with pytest.raises(SceneError, match=r"particles.list\[0\] spans 12 cells along the periodic x axis of 12 cells"):
        Scene.from_text(edit(text, "[12.0, 6.0, 8.0]", "[6.0, 6.0, 8.0]"))


def test_random_placement_gives_up_with_a_clear_message():
    with pytest.raises(SceneError, match=r"particles.count = 8 is not allowed here: after 4 particles.*found no room"):
        Scene.from_text(with_random(8, size="[24, 12, 24]"))


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("tau = 0.8", "tau = 0.51", "within 0.02 of 1/2"),
        ("tau = 0.8", "tau = 2.5", "above 2"),
        ("Ar = 4.15", "Ar = 4000.0", "Mach estimate"),
        ("[run]", "[forcing]\nmarker_spacing = 1.5\n\n[run]", "forcing.marker_spacing = 1.5 is above 1 cell"),
        ("[12.0, 6.0, 16.0]", "[12.0, 6.0, 12.5]", "particles 0 and 1, 0.5 cells apart"),
        ("[12.0, 6.0, 16.0]", "[12.0, 6.0, 21.5]", "particle 1, 0.5 cells from the z+ wall"),
    ],
)
def test_risky_choices_warn(old, new, words):
    scene = Scene.from_text(edit(BASE, old, new))
    assert any(words in warning for warning in scene.warnings()), scene.warnings()


def test_base_scene_has_no_warnings():
    assert Scene.from_text(BASE).warnings() == []


def test_check_prints_parameters_and_exits_0(capsys):
    assert main(["check", str(SCENES / "settling_rigid.toml")]) == 0
    out = capsys.readouterr().out
    assert "archimedes" in out and "4.15" in out
    assert "Mach estimate" in out


def test_check_of_a_bad_scene_exits_2_with_one_message(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(edit(BASE, "diameter = 4", "diameter = -4"))
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err == f"warpfib: {path}: particles.diameter = -4 is not allowed: must be a number of cells >= 1\n"


def test_check_of_a_missing_file_exits_2(tmp_path, capsys):
    path = tmp_path / "missing.toml"
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"warpfib: {path}: cannot read the scene file")
    assert "Traceback" not in err


def test_pairs_through_the_cell_list_are_the_brute_force_pairs():
    """close_pairs against every pair measured directly, over boxes from 3 cells (one cell of the
    list, wrapping onto itself) to 30, walled and periodic, spheres and long cylinders."""
    rng = np.random.default_rng(7)
    for _ in range(60):
        shape = str(rng.choice(["sphere", "cylinder"]))
        d = rng.uniform(1.0, 4.0)
        body = Particles(
            shape=shape,
            diameter=d,
            length=None if shape == "sphere" else d * rng.uniform(0.5, 5.0),
            gamma=1.0,
            rigid=True,
            motion="free",
        )
        box = tuple(int(n) for n in rng.integers(3, 30, 3))
        geometry = Geometry(body, Domain(box, tuple(rng.choice(["wall", "periodic"], 3))))
        n = int(rng.integers(2, 50))
        centres, axes = rng.random((n, 3)) * box, body_x(random_quaternions(rng, n))
        gap = rng.uniform(0.0, 3.0)
        brute = [
            (i, j, float(g))
            for i in range(n - 1)
            for j, g in enumerate(geometry.gaps(centres[i], axes[i], centres[i + 1 :], axes[i + 1 :]), start=i + 1)
            if g < gap
        ]
        found = geometry.close_pairs(centres, axes, gap)
        assert [pair[:2] for pair in found] == [pair[:2] for pair in brute]
        np.testing.assert_allclose([pair[2] for pair in found], [pair[2] for pair in brute])


SPHERES = """
[domain]
size = [200, 200, 200]
faces = {{ x = "wall", y = "periodic", z = "wall" }}
[fluid]
tau = 0.8
[particles]
shape = "sphere"
diameter = 2
count = {count}
[run]
steps = 1
"""


def test_twenty_thousand_spheres_place_in_seconds_without_overlap():
    start = time.perf_counter()
    scene = Scene.from_text(SPHERES.format(count=20_000))
    seconds = time.perf_counter() - start
    assert seconds < 10.0, seconds
    p, geometry = scene.particles, Geometry(scene.particles, scene.domain)
    assert p.count == 20_000
    sample = np.random.default_rng(0).choice(p.count, 200, replace=False)
    for i in sample:  # brute force: each sampled sphere against all others
        gaps = geometry.gaps(p.positions[i], p.axes[i], np.delete(p.positions, i, axis=0), np.delete(p.axes, i, axis=0))
        assert gaps.min() >= 1.0 - 1e-9  # the clearance of one cell
    walls = geometry.wall_gaps(p.positions, p.axes)
    assert walls.min() >= 1.0 - 1e-9


def test_tiny_axis_components_are_normalised_not_lost():
    scene = Scene.from_text(edit(BASE, "axis = [1.0, 0.0, 0.0]\n\n[run]", "axis = [1e-300, 1e-300, 0.0]\n\n[run]"))
    np.testing.assert_allclose(scene.particles.axes[1], [math.sqrt(0.5), math.sqrt(0.5), 0.0], atol=1e-12)


def test_mach_is_the_fastest_named_speed():
    walls = 'x = "wall", y = "wall", z = "wall" }\nwall_velocity = { "z+" = [0.2, 0.0, 0.0] }'
    scene = Scene.from_text(edit(BASE, 'x = "wall", y = "wall", z = "wall" }', walls))
    speeds = scene.speeds()
    assert set(speeds) == {"Stokes settling bound", "fastest wall"}
    assert speeds["fastest wall"] == 0.2 and speeds["Stokes settling bound"] == scene.settling_velocity()
    assert scene.mach() == pytest.approx(0.2 * math.sqrt(3.0))
    assert any("Mach estimate 0.346 (fastest wall 0.2)" in w for w in scene.warnings()), scene.warnings()


def test_every_warning_is_a_named_check():
    assert all(callable(check) and check.__name__ != "<lambda>" for check in WARNINGS)
    text = edit(edit(BASE, "tau = 0.8", "tau = 0.51"), "[run]", "[forcing]\nmarker_spacing = 1.5\n\n[run]")
    scene = Scene.from_text(text)
    assert scene.warnings() == [note for check in WARNINGS for note in check(scene)]
    assert len(scene.warnings()) == 3  # tau near 1/2, spacing, and near the stability map's tau window
