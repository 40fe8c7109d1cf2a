"""The load the walls of a lattice take by bounce-back momentum exchange (numpy, float64).

Between steps the lattice holds post-collision populations f*. At the next streaming a
population f*_q(x) whose link x -> x + c_q crosses a wall comes back to x as f_opp(q): the wall
takes 2 c_q f*_q(x). Its torque about a point X is (x - X) x 2 c_q f*_q(x): the link's midpoint
x + c_q / 2 gives the same, as c_q x c_q = 0.
"""

import numpy as np

from warpfib.kernels.lattice import C, W


class WallLoad:
    """Force and torque (about `centre`) the walls of `fluid` take at its next streaming."""

    def __init__(self, fluid, centre):
        nx, ny, nz = shape = fluid.config.shape
        k, j, i = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
        index = np.stack([i, j, k], axis=-1)
        lever = index + 0.5 - np.asarray(centre, np.float64)
        rows, cells, push = [], [], []
        for q in range(1, len(C)):
            end = index + C[q]
            crosses = np.zeros(end.shape[:3], bool)
            for a in range(3):
                if not fluid.config.periodic[a]:
                    crosses |= (end[..., a] < 0) | (end[..., a] >= shape[a])
            flat = np.flatnonzero(crosses)
            rows.append(np.full(len(flat), q))
            cells.append(flat)
            push.append(np.broadcast_to(2.0 * C[q], (len(flat), 3)))
        self._fluid = fluid
        self._rows, self._cells = np.concatenate(rows), np.concatenate(cells)
        self._push = np.concatenate(push).astype(np.float64)  # momentum per unit population
        self._turn = np.cross(lever.reshape(-1, 3)[self._cells], self._push)

    def measure(self) -> tuple:
        """(force, torque) the walls take at the next streaming, float64 (3,) each."""
        g = self._fluid.populations.numpy().reshape(len(C), -1)
        f = g[self._rows, self._cells].astype(np.float64) + W[self._rows]  # stored shifted: g = f - w
        return f @ self._push, f @ self._turn
