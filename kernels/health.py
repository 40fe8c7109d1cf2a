"""Device code of the divergence check: a count of the cells whose populations are not all finite.

One thread a cell adds its 19 stored populations: a NaN or an infinity anywhere makes the sum
non-finite (and so does a sum past the float32 range, which only a blown-up run reaches), and
only such a cell touches the counter, so a healthy lattice costs one read of the populations.
"""

import functools

import warp as wp

from warpfib.kernels.lattice import Q, STORAGE_DTYPES


@functools.cache
def make_count_nonfinite(storage: str):
    """Kernel over the grid (nz, ny, nx) adding 1 to count[0] for each cell with a non-finite population."""
    sdt = STORAGE_DTYPES[storage]

    @wp.kernel(enable_backward=False, module="unique")
    def count_nonfinite(g: wp.array4d(dtype=sdt), count: wp.array(dtype=int)):
        k, j, i = wp.tid()
        total = float(0.0)
        for q in range(wp.static(Q)):
            total += float(g[q, k, j, i])
        if not wp.isfinite(total):
            wp.atomic_add(count, 0, 1)

    return count_nonfinite
