"""The two stream–collide kernels give the same populations, bit for bit on the CPU: they differ
in how they stream, not in what they compute. On a GPU the compiler contracts multiply-adds into
FMAs per kernel, so there they agree to a few ulps (one population of 7182 differed by 1e-7 of
itself after 7 steps on an H200)."""

import numpy as np
import pytest
import warp as wp

from warpfib.fluid import STREAMS, Fluid, LatticeConfig

CASES = {
    "walls, moving, fp16": dict(
        storage="fp16",
        faces={f: "wall" for f in ("x-", "x+", "y-", "y+", "z-", "z+")},
        wall_velocity={"z+": (0.03, -0.01, 0.0), "x-": (0.0, 0.02, 0.0)},
    ),
    "mixed faces, force field": dict(faces={"y-": "wall", "y+": "wall"}, force_field=True),
    "periodic, bgk": dict(collision="bgk"),
}
SHAPE = (9, 7, 6)


def fluid_of(case, device, stream=None):
    return Fluid(LatticeConfig(SHAPE, 0.7, body_force=(1e-5, -2e-6, 3e-6), **CASES[case]), device, stream)


def run(case, device, stream=None, steps=7):
    fluid = fluid_of(case, device, stream)
    rng = np.random.default_rng(4)
    fluid.set_equilibrium(1.0 + 0.02 * rng.standard_normal(SHAPE), 0.02 * rng.standard_normal((*SHAPE, 3)))
    if fluid.config.force_field:
        fluid.force.assign(1e-4 * rng.standard_normal((*fluid.grid, 3)).astype(np.float32))
    fluid.advance(steps)
    return fluid.populations.numpy()


@pytest.mark.parametrize("case", CASES)
def test_both_kernels_and_the_default_give_the_same_populations(device, case):
    """branch is the reference; select and the storage's default (select in fp16, branch at its
    own block size in fp32) reproduce it, the fp16 case with its moving walls included."""
    baseline = run(case, device, "branch")
    assert np.abs(baseline).max() > 1e-3
    ulps = 0 if wp.get_device(device).is_cpu else 4  # the GPU's FMA contraction (module docstring)
    atol = ulps * np.finfo(baseline.dtype).eps * np.abs(baseline).max()
    np.testing.assert_allclose(run(case, device, "select"), baseline, rtol=0, atol=atol, err_msg="select")
    np.testing.assert_allclose(run(case, device), baseline, rtol=0, atol=atol, err_msg="the default")


@pytest.mark.parametrize("case", CASES)
def test_the_storage_picks_the_kernel_and_its_block_size(device, case, monkeypatch):
    """The rule of warpfib.fluid.STREAMS: fp32 runs branch at 128 threads a block, fp16 select at 256
    (then the clock's tick, kernels/clock.py)."""
    fluid = fluid_of(case, device)
    launched, launch = [], wp.launch

    def recording(kernel, *args, **kwargs):
        launched.append((kernel.func.__name__, kwargs.get("block_dim")))
        return launch(kernel, *args, **kwargs)

    monkeypatch.setattr(wp, "launch", recording)
    fluid.step()
    fp16 = fluid.config.storage == "fp16"
    assert launched == [("stream_collide_select", 256) if fp16 else ("stream_collide", 128), ("tick", None)]
    assert fluid.stream == ("select" if fp16 else "branch") and STREAMS[fluid.stream] == launched[0][1]


def test_an_unknown_kernel_names_the_setting():
    with pytest.raises(ValueError, match="stream = 'split' is not allowed; choose one of branch, select"):
        Fluid(LatticeConfig((3, 3, 3), 0.8), "cpu", "split")
