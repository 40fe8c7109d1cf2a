"""GPU-only: graph-captured steps equal eager steps bit for bit, and no step allocates."""

import numpy as np
import warp as wp

from warpfib.fluid import Fluid, LatticeConfig


def make(device):
    cfg = LatticeConfig((16, 12, 10), 0.7, faces={"z-": "wall", "z+": "wall"}, body_force=(1e-5, 0.0, 0.0))
    fluid = Fluid(cfg, device)
    rng = np.random.default_rng(0)
    fluid.set_equilibrium(1.0, 0.01 * rng.standard_normal((16, 12, 10, 3)))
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
