"""Pruning (method.md section 4) and backtracking: drop labelled successors, keep the best per (x, y, yaw, v)
cell through a hash table and atomics, sort the winners by value, keep N of them by a round-robin over coarse
diversity cells, then follow parents back from every leaf. Deterministic for any thread order: the best of a
cell is the atomic maximum of a 64-bit (value, -index) key, and the sorts are stable.
Twin: planner_warp/reference/pruning.py."""

import warp as wp

from .layout import BIG, EMPTY_CELL, INVALID_KEY, Candidates, Nodes, PlanParams
from .rng import GOLDEN, pcg_hash
from .trig import wrap

KEY_OFFSET = wp.constant(1073741824)  # 2^30: cell indices of either sign as positive integers
U32_SIGN = wp.constant(wp.uint32(0x80000000))
U32_ONES = wp.constant(wp.uint32(0xFFFFFFFF))
U64_LOW = wp.constant(wp.uint64(0xFFFFFFFF))


@wp.func
def cell_key(x: float, y: float, yaw: float, v: float, p: PlanParams) -> int:
    """Hash of the quantized (x, y, yaw, v) cell as a non-negative int32 below INVALID_KEY."""
    ix = int(wp.floor(x * p.inv_cx)) + KEY_OFFSET
    iy = int(wp.floor(y * p.inv_cy)) + KEY_OFFSET
    iw = int(wp.floor(wrap(yaw) * p.inv_cyaw)) + KEY_OFFSET
    iv = int(wp.floor(v * p.inv_cv)) + KEY_OFFSET
    h = pcg_hash(wp.uint32(ix) ^ pcg_hash(wp.uint32(iy) ^ pcg_hash(wp.uint32(iw) ^ pcg_hash(wp.uint32(iv)))))
    k = int(h >> wp.uint32(1))
    if k == INVALID_KEY:
        k = INVALID_KEY - 1
    return k


@wp.func
def ranked_value(v: float, i: int) -> wp.uint64:
    """(value, -index) as one unsigned 64-bit number whose order is the value's, ties to the lower index:
    the float's bits made monotone (flip all bits of negatives, set the sign bit of the others) in the high
    word, 0xFFFFFFFF - index in the low word."""
    b = wp.cast(v, wp.uint32)
    if (b & U32_SIGN) != wp.uint32(0):
        b = U32_ONES ^ b
    else:
        b = b | U32_SIGN
    return (wp.uint64(b) << wp.uint64(32)) | (U64_LOW - wp.uint64(i))


@wp.func
def insert_cell(
    cand: Candidates,
    i: int,
    p: PlanParams,
    layer: int,
    table_keys: wp.array(dtype=int),
    table_best: wp.array(dtype=wp.uint64),
    n_valid: wp.array(dtype=int),
):
    """Candidate i (unlabelled) into the best-per-cell table: an open-addressing hash table (linear probing,
    slots claimed by compare-and-swap) keeps per cell the atomic maximum of ranked_value, which is the same
    winner for any order of the threads. n_valid[layer] counts the unlabelled candidates; cand.slot gets i's slot.

    table_keys, table_best: (slots,) a power of two, empty (-1, 0) between steps."""
    wp.atomic_add(n_valid, layer, 1)
    k = cell_key(cand.x[i], cand.y[i], cand.yaw[i], cand.v[i], p)
    mask = table_keys.shape[0] - 1
    s = k & mask
    for _probe in range(table_keys.shape[0]):
        prev = wp.atomic_cas(table_keys, s, EMPTY_CELL, k)
        if prev == EMPTY_CELL or prev == k:
            wp.atomic_max(table_best, s, ranked_value(cand.value[i], i))
            cand.slot[i] = s
            return
        s = (s + 1) & mask


@wp.kernel(enable_backward=False)
def insert_cells(
    cand: Candidates,
    p: PlanParams,
    layer: int,
    table_keys: wp.array(dtype=int),
    table_best: wp.array(dtype=wp.uint64),
    n_valid: wp.array(dtype=int),
    n_win: wp.array(dtype=int),
):
    """Best candidate per (x, y, yaw, v) cell without sorting (insert_cell for every unlabelled candidate);
    n_win is reset. In a planning cycle the expansion kernel does the same at the end of each thread."""
    i = wp.tid()
    if i == 0:
        n_win[0] = 0
    if cand.label[i] == 0:
        insert_cell(cand, i, p, layer, table_keys, table_best, n_valid)


@wp.kernel(enable_backward=False)
def winner_keys(
    cand: Candidates,
    table_best: wp.array(dtype=wp.uint64),
    keys: wp.array(dtype=float),
    order: wp.array(dtype=int),
    n_win: wp.array(dtype=int),
):
    """keys = -value for the best candidate of each cell, +BIG for every other; order = identity. A stable sort
    then lists the winners in value order (ties by index) in order[0 : n_win]."""
    i = wp.tid()
    order[i] = i
    keys[i] = BIG
    if cand.label[i] == 0:
        if table_best[cand.slot[i]] == ranked_value(cand.value[i], i):
            keys[i] = 0.0 - cand.value[i]
            wp.atomic_add(n_win, 0, 1)


@wp.func
def diversity_key(x: float, y: float, v: float, p: PlanParams) -> int:
    """Hash of the diversity cell (coarse x, y, v) as a non-negative int32 (twin: reference coarse_keys)."""
    ix = int(wp.floor(x * p.inv_div_xy)) + KEY_OFFSET
    iy = int(wp.floor(y * p.inv_div_xy)) + KEY_OFFSET
    iv = int(wp.floor(v * p.inv_div_v)) + KEY_OFFSET
    h = pcg_hash(wp.uint32(ix) ^ pcg_hash(wp.uint32(iy) ^ pcg_hash(wp.uint32(iv) ^ GOLDEN)))
    k = int(h >> wp.uint32(1))
    if k == INVALID_KEY:
        k = INVALID_KEY - 1
    return k


@wp.kernel(enable_backward=False)
def diversity_slots(
    n_win: wp.array(dtype=int),
    win_order: wp.array(dtype=int),
    cand: Candidates,
    p: PlanParams,
    n_cand: int,
    stride: int,
    table: wp.array(dtype=int),
    keys: wp.array(dtype=int),
    pos: wp.array(dtype=int),
    table_keys: wp.array(dtype=int),
    table_best: wp.array(dtype=wp.uint64),
):
    """For the first `pool` value-sorted winners (launch dim): a slot of the diversity-cell hash table, one per
    distinct cell (slots claimed by compare-and-swap; the last slot is never used and marks "no winner"), as a
    short sort key; pos = value rank. Which slot a cell gets depends on thread order, but only the grouping
    matters: ranks within a cell come from the stable sort, in value order.
    Also empties the slots of the best-per-cell table this step used (candidates r, r + pool, ... of the
    n_cand, stride = the launch dim), which winner_keys has read by now: the table starts empty at every step."""
    r = wp.tid()
    c = r
    while c < n_cand:
        if cand.label[c] == 0:
            table_keys[cand.slot[c]] = EMPTY_CELL
            table_best[cand.slot[c]] = wp.uint64(0)
        c += stride
    pos[r] = r
    last = table.shape[0] - 1
    if r >= n_win[0]:
        keys[r] = last
        return
    i = win_order[r]
    k = diversity_key(cand.x[i], cand.y[i], cand.v[i], p)
    s = k & last
    if s == last:
        s = 0
    for _probe in range(last):
        prev = wp.atomic_cas(table, s, EMPTY_CELL, k)
        if prev == EMPTY_CELL or prev == k:
            keys[r] = s
            return
        s = s + 1
        if s == last:
            s = 0


@wp.kernel(enable_backward=False)
def diversity_heads(keys: wp.array(dtype=int), last: int, run_start: wp.array(dtype=int)):
    """After the stable sort by slot: the first position of every cell's run, by slot."""
    q = wp.tid()
    k = keys[q]
    if k != last:
        if q == 0:
            run_start[k] = q
        elif keys[q - 1] != k:
            run_start[k] = q


@wp.kernel(enable_backward=False)
def round_robin_ranks(
    keys: wp.array(dtype=int),
    pos: wp.array(dtype=int),
    run_start: wp.array(dtype=int),
    win_order: wp.array(dtype=int),
    table: wp.array(dtype=int),
    last: int,
    no_rank: int,
    rr_keys: wp.array(dtype=int),
    rr_order: wp.array(dtype=int),
):
    """Rank of each winner within its diversity cell (0 = the cell's best), written in value order, so that one
    stable sort by rank gives every cell's best first, then every second best, ..., each round in value order.
    Frees the table slots for the next step."""
    q = wp.tid()
    k = keys[q]
    r = pos[q]
    rr_order[r] = win_order[r]
    if k != last:
        rr_keys[r] = q - run_start[k]
        table[k] = EMPTY_CELL
    else:
        rr_keys[r] = no_rank


@wp.kernel(enable_backward=False)
def gather_survivors(
    order: wp.array(dtype=int), n_win: wp.array(dtype=int), layer: int, p: PlanParams, cand: Candidates, nodes: Nodes
):
    """Keep the N best: candidate order[r] becomes slot r of layer + 1 (r < min(n_win, N))."""
    r = wp.tid()
    n = wp.min(n_win[0], p.budget)
    if r == 0:
        nodes.count[layer + 1] = n
    if r >= n:
        return
    i = order[r]
    dst = (layer + 1) * p.budget + r
    nodes.x[dst] = cand.x[i]
    nodes.y[dst] = cand.y[i]
    nodes.yaw[dst] = cand.yaw[i]
    nodes.v[dst] = cand.v[i]
    nodes.a[dst] = cand.a[i]
    nodes.delta[dst] = cand.delta[i]
    nodes.parent[dst] = cand.parent[i]
    nodes.action[dst] = cand.action[i]
    nodes.feat[dst] = cand.feat[i]
    nodes.dist[dst] = cand.dist[i]
    nodes.value[dst] = cand.value[i]


@wp.kernel(enable_backward=False)
def backtrack(nodes: Nodes, p: PlanParams, paths: wp.array2d(dtype=int)):
    """paths[r, t] = slot in layer t of the node on leaf r's path (t = 0 .. H), -1 for empty leaves."""
    r = wp.tid()
    horizon = p.horizon
    if r >= nodes.count[horizon]:
        for t in range(horizon + 1):
            paths[r, t] = -1
        return
    s = r
    for step in range(horizon):
        t = horizon - step
        paths[r, t] = s
        s = nodes.parent[t * p.budget + s]
    paths[r, 0] = s
