"""The paper's Euler–Bernoulli beam operator (warpfib/beam.py) against analytic solutions."""

import numpy as np
import pytest

from warpfib.beam import BeamOperator

LENGTH = 2.0
L = 0.5 * LENGTH
EI = 3.0
K = 2.0 * np.pi / LENGTH


def cosine(x):
    """a = cos(2πx/ℓ): no net force or first moment. M = −(cos kx + 1)/k², w = ∫∫M/EI, ∫w = 0."""

    def shape(s):
        return -(-np.cos(K * s) / K**2 + 0.5 * s**2) / K**2 / EI

    mean = -(0.0 + L**2 / 6.0) / K**2 / EI  # the mean of shape over [−L, L]: ⟨cos⟩ = 0, ⟨s²/2⟩ = L²/6
    return np.cos(K * x), shape(x) - mean


def balanced_quintic(x):
    """a = ξ(ξ² − 3/5), ξ = x/L: odd, no first moment. M = L²/20 ξ(1 − ξ²)², w odd with w(±L) = 0."""
    xi = x / L
    w = L**4 / 20.0 * (xi**7 / 42.0 - xi**5 / 10.0 + xi**3 / 6.0 - 19.0 / 210.0 * xi) / EI
    return xi * (xi**2 - 0.6), w


def balanced_sine(x):
    """a = sin kx − β x, β = 3/(k L²) removes the first moment (an angular acceleration would)."""
    beta = 3.0 / (K * L**2)

    def shape(s):
        return np.sin(K * s) / K**4 - beta * s**5 / 120.0 + beta * L**2 * s**3 / 36.0

    return np.sin(K * x) - beta * x, (shape(x) - shape(L) * x / L) / EI


def relative_errors(case, n_s):
    """Max nodal and edge error over max |w| of the free–free beam, load in x2 and x3 (different shapes)."""
    beam = BeamOperator(n_s, LENGTH, "free")
    edges = -L + np.arange(n_s + 1) * beam.segment_length
    load, exact = case(beam.nodes)
    _, exact_edges = case(edges)
    w = beam.deflect(np.stack([load, -2.0 * load], axis=-1)[None], EI)
    scale = np.abs(exact).max()
    nodal = max(np.abs(w[0, :, 0] - exact).max(), np.abs(w[0, :, 1] + 2.0 * exact).max() / 2.0) / scale
    edge = np.abs(beam.edge_deflections(w)[0, :, 0] - exact_edges).max() / scale
    return nodal, edge


@pytest.mark.parametrize(
    "case, bound_at_20",
    [(cosine, 0.01), (balanced_quintic, 0.012), (balanced_sine, 0.013)],
    ids=["cosine", "balanced_quintic", "balanced_sine"],
)
def test_free_free_beam_converges_at_second_order(case, bound_at_20):
    # observed order log2(e(n_s)/e(2 n_s)) over n_s = 10, 20, 40 within 2 ± 0.4 (measured ratios
    # 3.8 … 5.0 from 10 to 20, 4.0 … 4.3 from 20 to 40); at n_s = 20 below bound_at_20 (measured
    # 0.29 %, 1.03 %, 1.21 % nodal: the odd loads are large at the ends for their small w)
    errors = np.array([relative_errors(case, n) for n in (10, 20, 40)])
    order = np.log2(errors[:-1] / errors[1:])
    assert np.all(np.abs(order - 2.0) < 0.4), order
    assert errors[1].max() < bound_at_20, errors[1]


def test_free_free_constraints_hold_to_round_off():
    # |∫w| and |w(−ℓ/2) − w(ℓ/2)| below 1e-12 of max|w| · ℓ and max|w| for a random load
    rng = np.random.default_rng(7)
    beam = BeamOperator(20, LENGTH, "free")
    w = beam.deflect(rng.normal(size=(4, 20, 2)), EI)
    scale = np.abs(w).max(axis=(1, 2))
    edges = beam.edge_deflections(w)
    assert np.all(np.abs(w.sum(axis=1) * beam.segment_length).max(axis=-1) < 1e-12 * scale * LENGTH)
    assert np.all(np.abs(edges[:, 0] - edges[:, -1]).max(axis=-1) < 1e-12 * scale)


def test_cantilever_tip_deflection_under_uniform_load():
    # tip q ℓ⁴/(8 EI) within 1 % at n_s = 20, error ratio ~4 (3.9 … 4.1) from 10 to 20 to 40;
    # clamp edge exactly 0, clamp-side node 0 to 1e-14 of the tip; nodal w within 1 % of
    # q s²(s² − 4ℓs + 6ℓ²)/(24 EI), also at second order
    q = 0.7
    tip, nodal = [], []
    for n_s in (10, 20, 40):
        beam = BeamOperator(n_s, LENGTH, "clamped")
        w = beam.deflect(np.full((1, n_s, 2), q), EI)
        edges = beam.edge_deflections(w)
        assert edges[0, 0].tolist() == [0.0, 0.0] and np.abs(w[0, 0]).max() < 1e-14 * edges[0, -1, 0]
        tip.append(edges[0, -1, 0] / (q * LENGTH**4 / (8.0 * EI)) - 1.0)
        s = beam.nodes + L
        exact = q * s**2 * (s**2 - 4.0 * LENGTH * s + 6.0 * LENGTH**2) / (24.0 * EI)
        nodal.append(np.abs(w[0, :, 0] - exact).max() / exact.max())
    tip, nodal = np.abs(tip), np.array(nodal)
    assert tip[1] < 0.01 and nodal[1] < 0.01
    assert np.all((tip[:-1] / tip[1:] > 3.9) & (tip[:-1] / tip[1:] < 4.1))
    assert np.all((nodal[:-1] / nodal[1:] > 3.6) & (nodal[:-1] / nodal[1:] < 4.4))


def test_deflection_is_linear_in_load_and_inverse_in_stiffness():
    # exact to 1e-13 relative: w(2a + b, EI) = 2 w(a) + w(b), per-body EI divides
    rng = np.random.default_rng(1)
    beam = BeamOperator(12, LENGTH)
    a, b = rng.normal(size=(2, 3, 12, 2))
    ei = np.array([1.0, 2.0, 5.0])
    lhs = beam.deflect(2.0 * a + b, ei)
    rhs = (2.0 * beam.deflect(a, 1.0) + beam.deflect(b, 1.0)) / ei[:, None, None]
    assert np.allclose(lhs, rhs, rtol=0, atol=1e-13 * np.abs(rhs).max())


@pytest.mark.parametrize(
    "make, name",
    [
        (lambda: BeamOperator(2, 1.0), "n_segments"),
        (lambda: BeamOperator(10.0, 1.0), "n_segments"),
        (lambda: BeamOperator(10, 0.0), "length"),
        (lambda: BeamOperator(10, 1.0, "pinned"), "ends"),
        (lambda: BeamOperator(10, 1.0).deflect(np.zeros((1, 9, 2)), 1.0), "load"),
        (lambda: BeamOperator(10, 1.0).deflect(np.zeros((1, 10, 2)), -1.0), "bending_stiffness"),
    ],
)
def test_bad_input_raises_naming_it(make, name):
    with pytest.raises(ValueError, match=name):
        make()
