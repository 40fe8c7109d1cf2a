"""Fixed-point sums for scattered atomics whose result must not depend on thread order.

Float atomic adds give a sum rounded in whatever order the threads arrive, so two runs of the
same step differ in the last bits on a GPU, and a resumed run drifts away from an
uninterrupted one. Integer addition is associative: values are added as int64 multiples of
2^-40 (resolution 9e-13, range +-8e6, far beyond any lattice-unit force), then read back as
floats, identical on every run.
"""

import warp as wp

RESOLUTION = 2.0**-40  # the value of one integer step (host side reads)
SCALE = wp.constant(1.0 / RESOLUTION)  # x * SCALE is exact in float32 (a power of two)
UNIT = wp.constant(wp.float64(RESOLUTION))


@wp.func
def add_vec3(acc: wp.array2d(dtype=wp.int64), i: int, v: wp.vec3):
    """acc[i] += v in fixed point (three integer atomics)."""
    for c in range(3):
        wp.atomic_add(acc, i, c, wp.int64(v[c] * SCALE))


@wp.func
def read_vec3(acc: wp.array2d(dtype=wp.int64), i: int):
    return wp.vec3(float(wp.float64(acc[i, 0]) * UNIT), float(wp.float64(acc[i, 1]) * UNIT),
                   float(wp.float64(acc[i, 2]) * UNIT))  # fmt: skip
