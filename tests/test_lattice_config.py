"""Bad lattice input fails with a ValueError that names the parameter and what is allowed."""

import pytest

from warpfib.fluid import LatticeConfig


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"tau": 0.5}, ["tau", "> 0.5"]),
        ({"tau": 0.3}, ["tau", "> 0.5"]),
        ({"tau": float("nan")}, ["tau", "> 0.5"]),
        ({"shape": (8, 2, 8)}, ["ny", ">= 3"]),
        ({"shape": (8, 8)}, ["shape", "three integers"]),
        ({"faces": {"x-": "wall", "x+": "periodic"}}, ["x-", "x+", "periodic", "wall"]),
        ({"faces": {"top": "wall"}}, ["top", "x-"]),
        ({"faces": {"z-": "slip"}}, ["z-", "wall", "periodic"]),
        ({"collision": "mrt"}, ["collision", "bgk", "trt"]),
        ({"storage": "fp64"}, ["storage", "fp32", "fp16"]),
        ({"wall_velocity": {"z+": (0.1, 0.0, 0.0)}}, ["wall_velocity", "z+", "none"]),
    ],
)
def test_bad_input_names_parameter_and_allowed_values(kwargs, words):
    args = {"shape": (8, 8, 8), "tau": 0.8} | kwargs
    with pytest.raises(ValueError) as err:
        LatticeConfig(**args)
    for word in words:
        assert word in str(err.value)


def test_wall_velocity_must_be_tangential():
    with pytest.raises(ValueError, match="normal component"):
        LatticeConfig((8, 8, 8), 0.8, faces={"z-": "wall", "z+": "wall"}, wall_velocity={"z+": (0.0, 0.0, 0.1)})


def test_trt_magic_parameter_and_bgk_rates():
    trt = LatticeConfig((4, 4, 4), 0.9)
    wp_, wm = trt.omegas
    assert (1 / wp_ - 0.5) * (1 / wm - 0.5) == pytest.approx(3 / 16)
    assert LatticeConfig((4, 4, 4), 0.9, collision="bgk").omegas == (1 / 0.9, 1 / 0.9)
