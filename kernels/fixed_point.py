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

vec3l = wp.types.vector(length=3, dtype=wp.int64)

# Sums of vectors that may meet non-finite values keep a fourth column, their count: integers
# have no NaN, so `read_checked` gives NaN where the float sum would have been non-finite.
COUNTED = 4
NONFINITE = wp.constant(3)


@wp.func
def fixed(v: wp.vec3):
    """v as an integer multiple of RESOLUTION (rounded toward zero)."""
    return vec3l(wp.int64(v[0] * SCALE), wp.int64(v[1] * SCALE), wp.int64(v[2] * SCALE))


@wp.func
def unfixed(v: vec3l):
    return wp.vec3(float(wp.float64(v[0]) * UNIT), float(wp.float64(v[1]) * UNIT), float(wp.float64(v[2]) * UNIT))


@wp.func
def add_fixed(acc: wp.array2d(dtype=wp.int64), i: int, v: vec3l):
    """acc[i] += v (three integer atomics)."""
    for c in range(3):
        wp.atomic_add(acc, i, c, v[c])


@wp.func
def add_vec3(acc: wp.array2d(dtype=wp.int64), i: int, v: wp.vec3):
    """acc[i] += v in fixed point (three integer atomics)."""
    add_fixed(acc, i, fixed(v))


@wp.func
def read_vec3(acc: wp.array2d(dtype=wp.int64), i: int):
    return unfixed(vec3l(acc[i, 0], acc[i, 1], acc[i, 2]))


@wp.func
def read_checked(acc: wp.array2d(dtype=wp.int64), i: int):
    """read_vec3 of a sum with a NONFINITE column: NaN if non-finite values were left out."""
    if acc[i, NONFINITE] != wp.int64(0):
        return wp.vec3(wp.nan)
    return read_vec3(acc, i)


@wp.kernel(enable_backward=False)
def read_loads(
    force_sums: wp.array2d(dtype=wp.int64),
    torque_sums: wp.array2d(dtype=wp.int64),
    force: wp.array(dtype=wp.vec3),
    torque: wp.array(dtype=wp.vec3),
):
    """Loads (force with a NONFINITE column, torque) from their fixed-point sums, one a thread."""
    i = wp.tid()
    force[i] = read_checked(force_sums, i)
    torque[i] = read_vec3(torque_sums, i)
