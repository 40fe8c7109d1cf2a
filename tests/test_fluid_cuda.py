"""GPU-only: graph-captured steps (lattice, immersed boundary) equal eager ones bit for bit, and
nothing allocates."""

import numpy as np
import warp as wp

from warpfib.fluid import Fluid, LatticeConfig


def make(device, shape=(16, 12, 10)):
    """A walled channel driven by a body force, from a random start."""
    cfg = LatticeConfig(shape, 0.7, faces={"z-": "wall", "z+": "wall"}, body_force=(1e-5, 0.0, 0.0))
    fluid = Fluid(cfg, device)
    rng = np.random.default_rng(0)
    fluid.set_equilibrium(1.0, 0.01 * rng.standard_normal((*shape, 3)))
    return fluid


def test_graph_replay_matches_eager_steps(cuda_device):
    eager, graph = make(cuda_device), make(cuda_device)
    for _ in range(11):
        eager.step()
    graph.advance(11)
    assert graph.steps == eager.steps == 11
    np.testing.assert_array_equal(graph.populations.numpy(), eager.populations.numpy())


def test_steps_allocate_nothing(cuda_device):
    fluid = make(cuda_device)
    fluid.advance(4)
    wp.synchronize_device(cuda_device)
    before = wp.get_mempool_used_mem_current(cuda_device)
    fluid.advance(10)
    wp.synchronize_device(cuda_device)
    assert wp.get_mempool_used_mem_current(cuda_device) == before


def test_immersed_boundary_is_graph_capturable_and_allocates_nothing(cuda_device):
    """The forcing reads nothing back and allocates nothing: a captured forcing replays to the
    eager one's force field and loads bit for bit (fixed-point sums, whatever the slot order)."""
    from warpfib.immersed import ImmersedBoundary
    from warpfib.markers import sphere_template

    cfg = LatticeConfig((20, 18, 16), 0.7, faces={"z-": "wall", "z+": "wall"}, force_field=True)
    fluid = Fluid(cfg, cuda_device)
    rng = np.random.default_rng(1)
    fluid.set_equilibrium(1.0, 0.01 * rng.standard_normal((20, 18, 16, 3)))
    t = sphere_template(8.0)
    pos = (t.positions + np.float32([10.2, 9.1, 8.3])).astype(np.float32)
    ib = ImmersedBoundary(fluid, t.areas, [0, t.count], [0], iterations=2)
    arrays = [
        wp.array(a, dtype=wp.vec3, device=cuda_device)
        for a in (pos, rng.normal(scale=0.01, size=pos.shape).astype(np.float32), np.float32([[10.2, 9.1, 8.3]]))
    ]
    ib.apply(*arrays)
    eager = fluid.force.numpy().copy(), ib.segment_force.numpy().copy(), ib.segment_torque.numpy().copy()
    wp.synchronize_device(cuda_device)
    before = wp.get_mempool_used_mem_current(cuda_device)
    ib.apply(*arrays)
    wp.synchronize_device(cuda_device)
    assert wp.get_mempool_used_mem_current(cuda_device) == before
    with wp.ScopedCapture(device=cuda_device) as capture:
        ib.apply(*arrays)
    wp.synchronize_device(cuda_device)
    before = wp.get_mempool_used_mem_current(cuda_device)
    for _ in range(3):
        wp.capture_launch(capture.graph)
    wp.synchronize_device(cuda_device)
    assert wp.get_mempool_used_mem_current(cuda_device) == before
    for got, want in zip((fluid.force, ib.segment_force, ib.segment_torque), eager):
        np.testing.assert_array_equal(got.numpy(), want)
    assert np.abs(eager[0]).max() > 1e-4
