"""Quasistatic Euler–Bernoulli bending of cylinders (paper §3.2), on the host, vectorised over bodies.

Per body the cylinder is a beam along body x1 from −ℓ/2 to ℓ/2, cut into n_s segments of length
Δx1 = ℓ/n_s. Nodes i = 0 … n_s − 1 sit at the segment centres x_i = −ℓ/2 + (i + ½) Δx1, edges
j = 0 … n_s at x_j = −ℓ/2 + j Δx1 (paper Fig. 3a). Loads a and deflections w are lateral: the
(x2, x3) components in the body frame, arrays (n_bodies, n_s, 2).

`BeamOperator` turns loads into deflections by one fixed n_s × n_s matrix (Eqs. 3–4 are linear);
`BeamOperator.bending_loads` gives the loads from the segment forces (Eqs. 1–2);
`segment_transforms` turns edge deflections into a rigid motion per segment (Fig. 3), which
`MarkerSet.place` applies to the markers.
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
            raise ValueError(f"n_segments = {n_segments!r} is not allowed; a bending beam needs an integer >= {MIN_SEGMENTS}")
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

    def delta_w(self, w: np.ndarray):
        """Δw = w(0) − w(ℓ/2) of the edge polyline (the centreline the markers follow), and |Δw|.

        w(0) is the edge at x1 = 0 (n_s even) or the mean of the middle segment's two edges
        (n_s odd). Returns (Δw (n, 2), |Δw| (n,)); the magnitude is the paper's tank measure.
        """
        edges = self.edge_deflections(w)
        delta = _middle(edges) - edges[:, -1]
        return delta, np.linalg.norm(delta, axis=-1)

    def exceeds_small_deflection(self, w: np.ndarray, diameter, limit: float = 0.1) -> np.ndarray:
        """Per body: True where |Δw| > limit · d, beyond the small-deflection range of Eq. 4."""
        return self.delta_w(w)[1] > limit * np.asarray(diameter, dtype=np.float64)

    def bending_loads(self, segment_force, linear_acceleration, angular_acceleration, mass, net_gravity) -> np.ndarray:
        """Lateral bending loads per unit length (n, n_s, 2) at the nodes, paper Eqs. 1–2.

        All vectors in the body frame: segment_force (n, n_s, 3), the total force (fluid +
        contacts) on each segment; linear_acceleration (n, 3), the world-frame acceleration of
        the centre in body components, R^T dv/dt (not d(R^T v)/dt); angular_acceleration (n, 3),
        R^T dω/dt; mass (n,) or one number, the mass these forces accelerate; net_gravity (n, 3),
        the body's gravity minus buoyancy, (m − m_f) g with m_f = m/γ.

            a = F_s/Δx1 + G/ℓ − α (du/dt + dω/dt × x1 e1),   α = mass/ℓ,
            a2 = b2 + G2/ℓ − α (du2/dt + x1 dω3/dt),   a3 = b3 + G3/ℓ − α (du3/dt − x1 dω2/dt).

        Dimensions: b = F_s/Δx1, G/ℓ and α du/dt are all force per length. The paper writes the
        gravity term α g (γ − 1); with α = m/ℓ that is γ times the net gravity per length, so it
        holds with α the displaced fluid's mass per length; here it is written as (m − m_f) g/ℓ.

        Balance: Σ_i a_i Δx1 = F_lat + G_lat − m du_lat/dt, zero for a free body with
        m du/dt = Σ F_s + G; the first moments Σ_i x_i a_2,i Δx1 = τ3 − I_line dω3/dt and
        Σ_i x_i a_3,i Δx1 = −(τ2 − I_line dω2/dt), with τ = Σ_i x_i e1 × F_s,i and the line
        inertia I_line = α Δx1 Σ_i x_i² = m ℓ²/12 (1 − 1/n_s²), are zero when dω_lat/dt = τ_lat/I_line.
        With the rigid cylinder's I22 = m (d²/16 + ℓ²/12) a first moment I_rot dω/dt is left, the
        torque that spins the cross-sections (I_rot = m d²/16); with M(±ℓ/2) = 0 the moment solve
        is then that of a beam carrying it as a uniform distributed couple (a Rayleigh beam, zero
        shear at the ends). The centripetal term ω × (ω × x1 e1) is left out, as in the paper.
        """
        n_s = self.n_segments
        force = np.asarray(segment_force, dtype=np.float64)
        if force.ndim != 3 or force.shape[1:] != (n_s, 3):
            raise ValueError(f"segment_force has shape {force.shape}; give (n_bodies, {n_s}, 3)")
        n = len(force)
        u_dot = _vectors(linear_acceleration, "linear_acceleration", n)
        omega_dot = _vectors(angular_acceleration, "angular_acceleration", n)
        gravity = _vectors(net_gravity, "net_gravity", n)
        per_length = np.broadcast_to(np.asarray(mass, dtype=np.float64), (n,))[:, None, None] / self.length
        x = self.nodes[None, :, None]
        rotation_part = x * np.stack([omega_dot[:, 2], -omega_dot[:, 1]], axis=-1)[:, None, :]
        return (
            force[..., 1:] / self.segment_length
            + gravity[:, None, 1:] / self.length
            - per_length * (u_dot[:, None, 1:] + rotation_part)
        )


def segment_transforms(edge_w: np.ndarray, length: float):
    """Per segment, the body-frame rigid motion that puts it on the deflected centreline (Fig. 3).

    edge_w (n, n_s + 1, 2) edge deflections. Segment s, centre c_s = (x_s, 0, 0), turns so that
    its unit axis e1 becomes t_s = (√(1 − |σ_s|²), σ_s) with slope σ_s = (w_e,s+1 − w_e,s)/Δx1: a
    turn by φ = arcsin |σ_s| about (0, −σ_3, σ_2)/|σ_s|. With one lateral component this is the
    paper's arcsin((w_e,s+1 − w_e,s)/Δx1) rotation; with two it is the single shortest turn
    (no twist about the axis, no dependence on an order of composition) whose lateral rise is
    exactly Δw_e. Each segment keeps its length Δx1; the edges keep their lateral deflection w_e
    and shift along x1 by the accumulated shortening Δx1 (1 − cos φ), counted from the centreline
    point at x1 = 0 (which stays), so neighbouring segments stay connected.

    Returns offset (n, n_s, 3) and quat (n, n_s, 4, xyzw): a body-frame point p of segment s goes
    to R_s p + offset_s, offset_s = c_s + D_s − R_s c_s, i.e. it turns about the undeformed segment
    centre c_s, which moves by D_s, the mean displacement of its two edges. Zero deflection gives
    offset 0 and quat (0, 0, 0, 1) exactly. Raises ValueError where a slope |σ_s| ≥ 1.
    """
    edge_w = np.asarray(edge_w, dtype=np.float64)
    if edge_w.ndim != 3 or edge_w.shape[2] != 2 or edge_w.shape[1] < 2:
        raise ValueError(f"edge_w has shape {edge_w.shape}; give (n_bodies, n_segments + 1, 2)")
    n_s = edge_w.shape[1] - 1
    h = float(length) / n_s
    slope = np.diff(edge_w, axis=1) / h
    sine_squared = slope[..., 0] ** 2 + slope[..., 1] ** 2
    if not np.all(sine_squared < 1.0):
        bodies = np.unique(np.nonzero(~(sine_squared < 1.0))[0])
        raise ValueError(f"segment slope |Δw_e|/Δx1 >= 1 (or not finite) on bodies {bodies[:10].tolist()}: far beyond small deflections")
    cosine = np.sqrt(1.0 - sine_squared)
    # 1 − cos φ written as sin²φ/(1 + cos φ): no cancellation, and exactly 0 for a straight segment
    one_minus_cos = sine_squared / (1.0 + cosine)
    accumulated = np.concatenate([np.zeros((len(edge_w), 1)), np.cumsum(h * one_minus_cos, axis=1)], axis=1)
    axial = _middle(accumulated)[:, None] - accumulated  # edge shift along x1; 0 where the centreline meets x1 = 0
    centre_axial = 0.5 * (axial[:, 1:] + axial[:, :-1])
    centre_lateral = 0.5 * (edge_w[:, 1:] + edge_w[:, :-1])

    # Columns are filled in place: np.stack along the last axis costs several times more here.
    # The turn in half-angle form, axis · sin(φ/2) = (0, −σ3, σ2) / (2 cos(φ/2)): no 0/0 when straight.
    half_cos = np.sqrt(0.5 * (1.0 + cosine))
    quat = np.empty(cosine.shape + (4,))
    quat[..., 0] = 0.0
    quat[..., 1] = -0.5 * slope[..., 1] / half_cos
    quat[..., 2] = 0.5 * slope[..., 0] / half_cos
    quat[..., 3] = half_cos
    # offset = D_s + (c_s − R_s c_s) = D_s + x_s (e1 − t_s), since R_s turns e1 into t_s
    x = -0.5 * length + (np.arange(n_s) + 0.5) * h
    offset = np.empty(cosine.shape + (3,))
    offset[..., 0] = centre_axial + x * one_minus_cos
    offset[..., 1] = centre_lateral[..., 0] - x * slope[..., 0]
    offset[..., 2] = centre_lateral[..., 1] - x * slope[..., 1]
    return offset, quat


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


def _middle(edge_values: np.ndarray) -> np.ndarray:
    """Value at x1 = 0 along axis 1 of edge values: the middle edge, or the middle segment's mean."""
    n_s = edge_values.shape[1] - 1
    return 0.5 * (edge_values[:, n_s // 2] + edge_values[:, (n_s + 1) // 2])


def _lateral(value, name: str, n_s: int) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != 3 or array.shape[1:] != (n_s, 2):
        raise ValueError(f"{name} has shape {array.shape}; give (n_bodies, {n_s}, 2)")
    return array


def _vectors(value, name: str, n: int) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (n, 3):
        raise ValueError(f"{name} has shape {array.shape}; give ({n}, 3)")
    return array
