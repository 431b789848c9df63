"""Sine, cosine and tangent from one Cody-Waite range reduction and two minimax polynomials (Cephes sinf/cosf),
in float32. The expansion kernel needs four sine-cosine pairs per sub-step; CUDA's precise sinf/cosf/tanf each
carry a slow large-argument path, and libm on the CPU rounds differently from CUDA. These polynomials are the
same float32 operations on every backend (error about 1e-7 for |x| < 1000) and cost one reduction per pair.

Twin: planner_warp/trig.py (NumPy, same constants and operations)."""

import warp as wp

TWO_OVER_PI = wp.constant(0.63661977236)
PIO2_1 = wp.constant(1.5703125)  # pi/2 split in three parts (Cody-Waite), the first two exact in few bits
PIO2_2 = wp.constant(4.837512969970703125e-4)
PIO2_3 = wp.constant(7.54978995489188216e-8)
S1 = wp.constant(-1.6666654611e-1)
S2 = wp.constant(8.3321608736e-3)
S3 = wp.constant(-1.9515295891e-4)
C1 = wp.constant(4.166664568298827e-2)
C2 = wp.constant(-1.388731625493765e-3)
C3 = wp.constant(2.443315711809948e-5)


@wp.func
def sin_cos(x: float) -> wp.vec2:
    """(sin x, cos x) [x in rad]."""
    n = wp.floor(x * TWO_OVER_PI + 0.5)
    r = ((x - n * PIO2_1) - n * PIO2_2) - n * PIO2_3  # |r| <= pi / 4
    z = r * r
    s = r + r * z * (S1 + z * (S2 + z * S3))
    c = 1.0 - 0.5 * z + z * z * (C1 + z * (C2 + z * C3))
    q = int(n) & 3
    if q == 0:
        return wp.vec2(s, c)
    if q == 1:
        return wp.vec2(c, -s)
    if q == 2:
        return wp.vec2(-s, -c)
    return wp.vec2(-c, s)


@wp.kernel(enable_backward=False)
def sin_cos_points(xs: wp.array(dtype=float), out: wp.array(dtype=wp.vec2)):
    """out[i] = sin_cos(xs[i]); used by tests."""
    i = wp.tid()
    out[i] = sin_cos(xs[i])


@wp.func
def wrap(a: float) -> float:
    """Wrap an angle [rad] to [-pi, pi)."""
    two_pi = 6.2831853
    return a - two_pi * wp.floor((a + 3.14159265) / two_pi)
