"""Twin of kernels/pruning.py, written with stable sorts instead of a hash table and atomics."""

from __future__ import annotations

import numpy as np

from drive_irl.world.trig import wrap

from .rng import GOLDEN, U32, pcg_hash

f32 = np.float32
INVALID_KEY = 2147483647
KEY_OFFSET = 1073741824


def cell_keys(c: dict[str, np.ndarray], p) -> np.ndarray:
    """Twin of kernels.pruning.cell_key: int64 keys in [0, INVALID_KEY)."""
    off = KEY_OFFSET
    q = lambda z, inv: (np.floor(z * f32(inv)).astype(np.int64) + off).astype(U32)  # noqa: E731
    h = pcg_hash(
        q(c["x"], p.inv_cx)
        ^ pcg_hash(q(c["y"], p.inv_cy) ^ pcg_hash(q(wrap(c["yaw"]), p.inv_cyaw) ^ pcg_hash(q(c["v"], p.inv_cv))))
    )
    k = (h >> U32(1)).astype(np.int64)
    return np.where(k == INVALID_KEY, INVALID_KEY - 1, k)


def prune_reference(c: dict[str, np.ndarray], budget: int, p) -> np.ndarray:
    """Indices of the kept candidates in rank order: drop labelled, best per cell (ties by index), then N of the
    best pool x N cells by a round-robin over diversity cells. The same result as the Warp planner (which finds
    the best per cell with a hash table and atomics, then sorts), written with stable sorts."""
    n = len(c["value"])
    valid = c["label"] == 0
    key_v = np.where(valid, f32(0.0) - c["value"], f32(3.0e38)).astype(f32)
    order = np.argsort(key_v, kind="stable")
    ck = np.where(valid[order], cell_keys({k: c[k][order] for k in ("x", "y", "yaw", "v")}, p), INVALID_KEY)
    o2 = np.argsort(ck, kind="stable")
    ck2 = ck[o2]
    first = ck2 != INVALID_KEY
    first[1:] &= ck2[1:] != ck2[:-1]
    flags = np.zeros(n, dtype=bool)
    flags[o2[first]] = True  # o2 holds value ranks
    win_order = order[flags]  # winners in value order, ties by index
    n_win = len(win_order)
    # Diversity over the best `pool` winners: round-robin over coarse (x, y, v) cells, each in value order.
    pool = min(n, p_pool(p, budget))
    w = win_order[:pool]
    ck = np.full(pool, INVALID_KEY, dtype=np.int64)
    ck[: len(w)] = coarse_keys({k: c[k][w] for k in ("x", "y", "v")}, p)
    o4 = np.argsort(ck, kind="stable")  # o4[q] = value rank of the q-th element
    ck4 = ck[o4]
    start = np.ones(pool, dtype=bool)
    start[1:] = ck4[1:] != ck4[:-1]
    start_idx = np.maximum.accumulate(np.where(start, np.arange(pool), 0))
    rank = np.arange(pool) - start_idx
    key = np.where(ck4 != INVALID_KEY, rank.astype(np.int64) * pool + o4, INVALID_KEY)
    o5 = np.argsort(key, kind="stable")
    return w[o4[o5][: min(n_win, pool, budget)]]


def p_pool(p, budget: int) -> int:
    return p.diversity_pool * budget


def coarse_keys(c: dict[str, np.ndarray], p) -> np.ndarray:
    """Twin of the diversity-cell key of kernels.pruning.diversity_key."""
    off = KEY_OFFSET
    q = lambda z, inv: (np.floor(z * f32(inv)).astype(np.int64) + off).astype(U32)  # noqa: E731
    h = pcg_hash(
        q(c["x"], p.inv_div_xy) ^ pcg_hash(q(c["y"], p.inv_div_xy) ^ pcg_hash(q(c["v"], p.inv_div_v) ^ GOLDEN))
    )
    k = (h >> U32(1)).astype(np.int64)
    return np.where(k == INVALID_KEY, INVALID_KEY - 1, k)
