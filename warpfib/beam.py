"""The paper's quasistatic Euler–Bernoulli beam (§3.2): its load → deflection operator, in numpy.

Per body the cylinder is a beam along body x1 from −ℓ/2 to ℓ/2, cut into n_s segments of length
Δx1 = ℓ/n_s. Nodes i = 0 … n_s − 1 sit at the segment centres x_i = −ℓ/2 + (i + ½) Δx1, edges
j = 0 … n_s at x_j = −ℓ/2 + j Δx1 (paper Fig. 3a). Loads a and deflections w are lateral: the
(x2, x3) components in the body frame, arrays (n_bodies, n_s, 2).

`BeamOperator` turns loads into deflections by one fixed n_s × n_s matrix (Eqs. 3–4 are linear)
and nodal into edge deflections; the linear beam model of warpfib/fiber.py applies both on the
device (the loads of Eqs. 1–2 and the segment motions of Fig. 3 are kernels/fiber.py's).
"""

import numpy as np

ENDS = ("free", "clamped")
MIN_SEGMENTS = 3  # fewer nodes cannot bend under the free-end constraints


class BeamOperator:
    """Load → deflection of n_s-segment beams with the given ends, one matrix for all bodies.

    ends="free" (a suspended cylinder, paper): M(±ℓ/2) = 0, ∫w dx1 = 0, w(−ℓ/2) = w(ℓ/2).
    ends="clamped" (a cantilever fixed at x1 = −ℓ/2): w = w' = 0 there, M = M' = 0 at +ℓ/2.

    Central differences f''_i ≈ (f_{i+1} − 2 f_i + f_{i−1}) / Δx1² at the nodes; a ghost node f_{−1}
    or f_{n_s} lies half a segment beyond an end edge, whose value is (ghost + end node)/2 and
    slope (outer − inner)/Δx1. How each condition is written:

    free, moment    M''_i = a_i at every node; M(±ℓ/2) = 0 gives the ghosts M_{−1} = −M_0,
                    M_{n_s} = −M_{n_s−1}.
    free, deflection  w''_i = M_i/EI at the inner nodes 1 … n_s − 2; the two end-node equations
                    are replaced by the constraints  Σ_i w_i = 0 (the midpoint rule for ∫w dx1)
                    and w_e,0 = w_e,n_s with the end edge values of `edge_deflections`.
    clamped, moment  M = M' = 0 at the free end: (M_{n_s−1} + M_{n_s})/2 = 0 and
                    M_{n_s} − M_{n_s−1} = 0, so M_{n_s−1} = M_{n_s} = 0; M''_i = a_i at nodes
                    1 … n_s − 1. Node 0's equation only fixes the clamp-side ghost, so a_0 does
                    not enter (the clamp takes it; the nodal moments change by O(Δx1²)).
    clamped, deflection  w = w' = 0 at the clamp: (w_{−1} + w_0)/2 = 0 and w_0 − w_{−1} = 0, so
                    w_0 = 0; w''_i = M_i/EI at nodes 0 … n_s − 2.

    Edge values (`edge_deflections`): inner edges are the mean of their two nodes; the edge at a
    free end is the linear extrapolation (3 w_end − w_next)/2, since a free end carries no
    moment (w'' = 0 there); at the clamp it is 0. The free-end extrapolation equals a ghost with
    zero curvature at the end node: the clamped case has M_{n_s−1} = 0 anyway, and the free case
    drops the end-node curvature M_0/EI, which is O(Δx1²) for a balanced load (M = M' = 0 at a
    free end). Measured error against analytic solutions: O(Δx1²), e.g. the cantilever tip under
    a uniform load is (1 − 1/n_s²) q ℓ⁴/(8 EI) (tests/test_beam.py).
    """

    def __init__(self, n_segments: int, length: float, ends: str = "free"):
        if isinstance(n_segments, bool) or not isinstance(n_segments, (int, np.integer)) or n_segments < MIN_SEGMENTS:
            raise ValueError(
                f"n_segments = {n_segments!r} is not allowed; a bending beam needs an integer >= {MIN_SEGMENTS}"
            )
        if isinstance(length, bool) or not np.isfinite(length) or length <= 0:
            raise ValueError(f"length = {length!r} is not allowed; it must be a finite number > 0")
        if ends not in ENDS:
            raise ValueError(f"ends = {ends!r} is not allowed; choose one of {', '.join(ENDS)}")
        n = int(n_segments)
        self.n_segments, self.length, self.ends = n, float(length), ends
        self.segment_length = self.length / n
        self.nodes = -0.5 * self.length + (np.arange(n) + 0.5) * self.segment_length
        self.edge_map = _edge_map(n, ends)  # (n_s + 1, n_s): nodal w -> edge w
        moment, load_rows = _moment_system(n, ends)
        curvature, moment_rows = _deflection_system(n, ends, self.edge_map)
        h2 = self.segment_length**2
        moment_of_load = np.linalg.solve(moment, h2 * load_rows)
        # (n_s, n_s): deflection of a unit-EI beam per nodal load
        self.response = np.linalg.solve(curvature, h2 * moment_rows @ moment_of_load)

    def deflect(self, load: np.ndarray, bending_stiffness) -> np.ndarray:
        """Nodal deflections (n, n_s, 2) of loads per unit length (n, n_s, 2); EI one number or (n,)."""
        load = _lateral(load, "load", self.n_segments)
        ei = np.broadcast_to(np.asarray(bending_stiffness, dtype=np.float64), (len(load),))
        if not np.all(np.isfinite(ei) & (ei > 0)):
            raise ValueError(f"bending_stiffness must be finite and > 0 for every body; got {ei[:6]!r}")
        return (self.response @ load) / ei[:, None, None]

    def edge_deflections(self, w: np.ndarray) -> np.ndarray:
        """Edge deflections (n, n_s + 1, 2) of nodal ones (n, n_s, 2); rules in the class docstring."""
        return self.edge_map @ _lateral(w, "w", self.n_segments)


def _moment_system(n: int, ends: str):
    """(K, S) with K M = Δx1² S a: the moment equations of the class docstring, scaled by Δx1²."""
    k = _second_difference(n)
    rows = np.eye(n)
    if ends == "free":
        k[0, 0] = k[-1, -1] = -3.0  # ghosts −M_0, −M_{n−1}
    else:
        k[-1, -1] = -2.0  # ghost M_n = 0
        k[0] = 0.0
        k[0, -1] = 1.0  # row 0 holds M_{n−1} = 0
        rows[0, 0] = 0.0
    return k, rows


def _deflection_system(n: int, ends: str, edge_map: np.ndarray):
    """(K, S) with K w = Δx1² S M / EI: the deflection equations of the class docstring."""
    k = _second_difference(n)
    if ends == "free":
        k[0] = 1.0  # Σ w_i = 0
        k[-1] = edge_map[0] - edge_map[-1]  # w_e,0 = w_e,n
        rows = np.eye(n)
        rows[0, 0] = rows[-1, -1] = 0.0
        return k, rows
    # Row i + 1 holds the equation of node i (0 … n − 2, ghost w_{−1} = 0); row 0 holds w_0 = 0.
    clamped = np.zeros((n, n))
    clamped[0, 0] = 1.0
    clamped[1:] = k[:-1]
    return clamped, np.eye(n, k=-1)


def _edge_map(n: int, ends: str) -> np.ndarray:
    """(n + 1, n): inner edges the mean of two nodes; ends extrapolated (free) or 0 (clamp)."""
    e = np.zeros((n + 1, n))
    inner = np.arange(1, n)
    e[inner, inner - 1] = e[inner, inner] = 0.5
    e[-1, -1], e[-1, -2] = 1.5, -0.5
    if ends == "free":
        e[0, 0], e[0, 1] = 1.5, -0.5
    return e


def _second_difference(n: int) -> np.ndarray:
    return np.diag(np.full(n, -2.0)) + np.diag(np.ones(n - 1), 1) + np.diag(np.ones(n - 1), -1)


def _lateral(value, name: str, n_s: int) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != 3 or array.shape[1:] != (n_s, 2):
        raise ValueError(f"{name} has shape {array.shape}; give (n_bodies, {n_s}, 2)")
    return array
