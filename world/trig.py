"""NumPy twin of kernels/trig.py: (sin x, cos x) from a Cody-Waite reduction and Cephes polynomials, float32."""

from __future__ import annotations

import numpy as np

f32 = np.float32
TWO_OVER_PI = f32(0.63661977236)
PIO2 = (f32(1.5703125), f32(4.837512969970703125e-4), f32(7.54978995489188216e-8))
S = (f32(-1.6666654611e-1), f32(8.3321608736e-3), f32(-1.9515295891e-4))
C = (f32(4.166664568298827e-2), f32(-1.388731625493765e-3), f32(2.443315711809948e-5))


def sin_cos(x) -> tuple[np.ndarray, np.ndarray]:
    """(sin x, cos x), elementwise, float32, the same operations as the kernel function."""
    x = np.asarray(x, dtype=f32)
    n = np.floor(x * TWO_OVER_PI + f32(0.5))
    r = ((x - n * PIO2[0]) - n * PIO2[1]) - n * PIO2[2]
    z = r * r
    s = r + r * z * (S[0] + z * (S[1] + z * S[2]))
    c = f32(1.0) - f32(0.5) * z + z * z * (C[0] + z * (C[1] + z * C[2]))
    q = n.astype(np.int64) & 3
    sin = np.select([q == 0, q == 1, q == 2], [s, c, -s], -c).astype(f32)
    cos = np.select([q == 0, q == 1, q == 2], [c, -s, -c], s).astype(f32)
    return sin, cos


def wrap(a):
    """Twin of kernels.trig.wrap: an angle [rad] to [-pi, pi), float32."""
    two_pi = f32(6.2831853)
    return a - two_pi * np.floor((a + f32(3.14159265)) / two_pi)
