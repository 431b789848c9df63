"""Twin of kernels/rng.py: counter-based random numbers and hashing on uint32 arrays."""

from __future__ import annotations

import numpy as np

U32 = np.uint32
f32 = np.float32
GOLDEN = U32(2654435769)


def pcg_hash(x: np.ndarray) -> np.ndarray:
    """Twin of kernels.rng.pcg_hash on uint32 arrays (wrapping arithmetic)."""
    x = np.asarray(x, dtype=U32)
    with np.errstate(over="ignore"):
        state = x * U32(747796405) + U32(2891336453)
        word = ((state >> ((state >> U32(28)) + U32(4))) ^ state) * U32(277803737)
    return (word >> U32(22)) ^ word


def unit_float(h: np.ndarray) -> np.ndarray:
    return (h >> U32(8)).astype(f32) * f32(5.9604645e-08)
