"""The scene keys of fibers that break: particles.break_strain and particles.break_weibull_modulus,
their refusals, and the fibers' strengths they give (Particles.break_strains)."""

import dataclasses
import math

import numpy as np
import pytest

from warpfib.scene import Scene, SceneError
from test_scene import BASE, edit, with_random

FLEXIBLE = ("gamma = 1.25", "gamma = 1.25\nrigid = false\nbending_stiffness = 300.0")


def flexible(extra="", text=BASE):
    """BASE's cylinders as rods (l = 12, 6 segments), with `extra` particle keys."""
    return edit(text, *FLEXIBLE).replace("bending_stiffness = 300.0", "bending_stiffness = 300.0\n" + extra)


def test_a_scene_without_the_keys_does_not_break():
    p = Scene.from_text(flexible()).particles
    assert p.break_strain is None and p.break_weibull_modulus is None
    assert np.all(np.isinf(p.break_strains)) and p.break_strains.shape == (2,)


def test_break_strain_alone_is_every_fiber_strength():
    p = Scene.from_text(flexible("break_strain = 0.05")).particles
    assert p.break_strain == 0.05 and p.break_weibull_modulus is None
    np.testing.assert_array_equal(p.break_strains, [0.05, 0.05])
    assert p.break_strains.dtype == np.float64


def test_the_placement_is_the_same_with_the_strengths_drawn():
    plain = Scene.from_text(flexible(text=with_random(6, seed=5))).particles
    extra = "break_strain = 0.05\nbreak_weibull_modulus = 3.0"
    weibull = Scene.from_text(flexible(extra, with_random(6, seed=5))).particles
    np.testing.assert_array_equal(plain.positions, weibull.positions)
    np.testing.assert_array_equal(plain.quaternions, weibull.quaternions)
    assert len(set(weibull.break_strains)) == 6  # drawn, not equal


@pytest.mark.parametrize("modulus", [2.0, 5.0])
def test_weibull_strengths_have_the_median_and_spread_of_their_modulus(modulus):
    """Over 20 000 fibers the sample median sits within 2 % of break_strain (ln 2)^(1/m) (its
    standard error is below 0.5 % for these m) and the quartile ratio within 3 % of
    (ln 4 / ln(4/3))^(1/m)."""
    p = Scene.from_text(flexible(f"break_strain = 0.04\nbreak_weibull_modulus = {modulus}\nseed = 7")).particles
    many = dataclasses.replace(p, positions=np.zeros((20_000, 3)), quaternions=np.tile([0, 0, 0, 1.0], (20_000, 1)))
    strengths = many.break_strains
    assert strengths.shape == (20_000,) and np.all(strengths > 0)
    median = 0.04 * math.log(2) ** (1 / modulus)
    q25, q75 = np.quantile(strengths, [0.25, 0.75])
    ratio = (math.log(4) / math.log(4 / 3)) ** (1 / modulus)
    print(f"m = {modulus}: median {np.median(strengths) / median:.4f}, quartile ratio {q75 / q25 / ratio:.4f} of exact")
    assert np.median(strengths) == pytest.approx(median, rel=0.02)
    assert q75 / q25 == pytest.approx(ratio, rel=0.03)
    np.testing.assert_array_equal(strengths, many.break_strains)  # reproducible
    other = dataclasses.replace(many, seed=8).break_strains
    assert not np.array_equal(strengths, other)


BAD = {
    "zero strain": ("break_strain = 0.0", ["particles.break_strain = 0 is not allowed", "0 < epsilon_b <= 0.5"]),
    "strain above one half": ("break_strain = 0.6", ["particles.break_strain = 0.6 is not allowed", "<= 0.5"]),
    "strain not a number": ('break_strain = "weak"', ['particles.break_strain = "weak" is not allowed']),
    "modulus alone": ("break_weibull_modulus = 3.0", ["particles.break_weibull_modulus", "particles.break_strain"]),
    "modulus zero": (
        "break_strain = 0.05\nbreak_weibull_modulus = 0.0",
        ["particles.break_weibull_modulus = 0 is not allowed", "0 < m <= 100"],
    ),
    "modulus above 100": (
        "break_strain = 0.05\nbreak_weibull_modulus = 150.0",
        ["particles.break_weibull_modulus = 150 is not allowed", "<= 100"],
    ),
    "linear beam": (
        'break_strain = 0.05\nbending = "linear"',
        ['particles.break_strain needs particles.bending = "rod"', 'particles.bending = "linear"'],
    ),
    "seed of a list without a modulus": ("break_strain = 0.05\nseed = 3", ["particles.seed is for random placement"]),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_break_keys_are_named(case):
    extra, fragments = BAD[case]
    with pytest.raises(SceneError) as err:
        Scene.from_text(flexible(extra))
    for fragment in fragments:
        assert fragment in str(err.value)


def test_rigid_and_sphere_particles_do_not_break():
    with pytest.raises(SceneError, match="particles.break_strain needs particles.rigid = false"):
        Scene.from_text(edit(BASE, "gamma = 1.25", "gamma = 1.25\nbreak_strain = 0.05"))
    sphere = edit(edit(BASE, 'shape = "cylinder"', 'shape = "sphere"'), "aspect = 3\n", "")
    with pytest.raises(SceneError, match='particles.break_strain needs particles.shape = "cylinder"'):
        Scene.from_text(edit(sphere, "gamma = 1.25", "gamma = 1.25\nbreak_strain = 0.05"))


def test_a_listed_scene_takes_the_seed_of_its_strengths():
    keys = "break_strain = 0.05\nbreak_weibull_modulus = 4.0\nseed = "
    first, again, other = (Scene.from_text(flexible(keys + s)).particles.break_strains for s in "112")
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
