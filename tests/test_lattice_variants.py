"""Every stream–collide variant (kernel, row pitch, block size) gives the baseline's populations
bit for bit on the CPU: they differ in how they stream, not in what they compute. On a GPU the
compiler contracts multiply-adds into FMAs per kernel, so there they agree to a few ulps (one
population of 7182 differed by 1e-7 of itself after 7 steps on an H200)."""

import numpy as np
import pytest
import warp as wp

from warpfib.fluid import Fluid, LatticeConfig, LatticeVariant

VARIANTS = [LatticeVariant(kernel=k, pitch=p) for k, p in
            [("select", 1), ("split", 1), ("split_pairs", 1), ("branch", 8), ("select", 32), ("split_pairs", 32)]]  # fmt: skip
# Other block sizes and launch bounds compile the lattice module again on a GPU: one case only.
COMPILED_AGAIN = [LatticeVariant(kernel="split", block_dim=128), LatticeVariant(kernel="split_pairs", min_blocks=3),
                  LatticeVariant(min_blocks=4)]  # fmt: skip
CASES = {
    "walls, moving, fp16": dict(storage="fp16", faces={f: "wall" for f in ("x-", "x+", "y-", "y+", "z-", "z+")},
                                wall_velocity={"z+": (0.03, -0.01, 0.0), "x-": (0.0, 0.02, 0.0)}),  # fmt: skip
    "mixed faces, force field": dict(faces={"y-": "wall", "y+": "wall"}, force_field=True),
    "periodic, bgk": dict(collision="bgk"),
}


def run(case, variant, device, steps=7):
    shape = (9, 7, 6)
    fluid = Fluid(LatticeConfig(shape, 0.7, body_force=(1e-5, -2e-6, 3e-6), **CASES[case]), device, variant)
    rng = np.random.default_rng(4)
    fluid.set_equilibrium(1.0 + 0.02 * rng.standard_normal(shape), 0.02 * rng.standard_normal((*shape, 3)))
    if fluid.config.force_field:
        fluid.force.assign(1e-4 * rng.standard_normal((*fluid.grid, 3)).astype(np.float32))
    fluid.advance(steps)
    return fluid.populations.numpy()


@pytest.mark.parametrize("case", CASES)
def test_variants_match_the_baseline(device, case):
    baseline = run(case, LatticeVariant(), device)
    assert np.abs(baseline).max() > 1e-3
    ulps = 0 if wp.get_device(device).is_cpu else 4  # the GPU's FMA contraction (module docstring)
    atol = ulps * np.finfo(baseline.dtype).eps * np.abs(baseline).max()
    for variant in VARIANTS + (COMPILED_AGAIN if case == next(iter(CASES)) else []):
        np.testing.assert_allclose(run(case, variant, device), baseline, rtol=0, atol=atol, err_msg=variant.name)


def test_padded_rows_hold_the_same_populations_for_readers(device):
    """A padded pitch is invisible from outside: populations have the grid's shape, load and
    mass work as without it."""
    cfg = LatticeConfig((5, 4, 3), 0.8)
    fluid = Fluid(cfg, device, LatticeVariant(pitch=16))
    assert fluid.populations.shape == (19, 3, 4, 5)
    g = np.random.default_rng(0).normal(scale=1e-3, size=(19, 3, 4, 5)).astype(np.float32)
    fluid.load_populations(g, 3)
    np.testing.assert_array_equal(fluid.populations.numpy(), g)
    assert fluid.mass() == pytest.approx(float(g.astype(np.float64).sum()) + 60, abs=1e-9)


def test_bad_variant_names_the_setting():
    with pytest.raises(ValueError, match="kernel = 'fast'.*branch, select, split"):
        LatticeVariant(kernel="fast")
    with pytest.raises(ValueError, match="pitch = 0"):
        LatticeVariant(pitch=0)
