"""Counter-based random numbers and hashing (twin: planner_warp/reference/rng.py)."""

import warp as wp

PCG_MUL = wp.constant(wp.uint32(747796405))
PCG_INC = wp.constant(wp.uint32(2891336453))
PCG_OUT = wp.constant(wp.uint32(277803737))
GOLDEN = wp.constant(wp.uint32(2654435769))  # 2^32 / golden ratio: decorrelates two hashes of one counter


@wp.func
def pcg_hash(x: wp.uint32) -> wp.uint32:
    """PCG-RXS-M-XS 32-bit hash."""
    state = x * PCG_MUL + PCG_INC
    word = ((state >> ((state >> wp.uint32(28)) + wp.uint32(4))) ^ state) * PCG_OUT
    return (word >> wp.uint32(22)) ^ word


@wp.func
def unit_float(h: wp.uint32) -> float:
    """[0, 1) from the top 24 bits (exact in float32)."""
    return float(h >> wp.uint32(8)) * 5.9604645e-08
