"""Device code of the halo exchange between z slabs (warpfib/parallel/halo.py).

A cell pulls its population q from the cell at -c_q, so across a face between slabs only the
five populations with c_z = +1 (for the slab above) or c_z = -1 (for the slab below) are read:
`pack_face` copies those of one plane into a contiguous (5, ny, nx) buffer, `unpack_face` writes
a received buffer into a ghost plane.
"""

import functools

import numpy as np
import warp as wp

from warpfib.kernels.lattice import C, STORAGE_DTYPES

vec5i = wp.types.vector(length=5, dtype=int)

UP = vec5i(*(int(q) for q in np.flatnonzero(C[:, 2] == 1)))  # the populations that stream to z + 1
DOWN = vec5i(*(int(q) for q in np.flatnonzero(C[:, 2] == -1)))


@functools.cache
def make_face_kernels(storage: str):
    """(pack_face, unpack_face) for one storage type; `up` != 0 selects UP, else DOWN."""
    sdt = STORAGE_DTYPES[storage]

    @wp.kernel(enable_backward=False, module="unique")
    def pack_face(g: wp.array4d(dtype=sdt), k: int, up: int, face: wp.array3d(dtype=sdt)):
        n, j, i = wp.tid()
        q = wp.where(up != 0, UP[n], DOWN[n])
        face[n, j, i] = g[q, k, j, i]

    @wp.kernel(enable_backward=False, module="unique")
    def unpack_face(face: wp.array3d(dtype=sdt), k: int, up: int, g: wp.array4d(dtype=sdt)):
        n, j, i = wp.tid()
        q = wp.where(up != 0, UP[n], DOWN[n])
        g[q, k, j, i] = face[n, j, i]

    return pack_face, unpack_face
