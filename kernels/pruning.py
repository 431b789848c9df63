"""Pruning (method.md section 4) and backtracking: drop labelled successors, keep the best per (x, y, yaw, v)
cell through a hash table and atomics, sort the winners by value, keep N of them by a round-robin over coarse
diversity cells, then follow parents back from every leaf. Deterministic for any thread order: the best of a
cell is the atomic maximum of a 64-bit (value, -index) key, the sorts are stable, and the winners sorted by
value are gathered in index order first (prefix sums, not atomics: winner_flags, compact_winners), so that
sorting only them orders them as the sort of every candidate would.

Every kernel serves a batch of B independent cycles (PlanParams.batch): each cycle has its own block of every
array and its own region of each hash table, and every sort key carries the cycle's index in its high bits, so
one sort orders all cycles at once, each exactly as it would be alone.
Twin: planner_warp/reference/pruning.py."""

import warp as wp

from .layout import BIG, EMPTY_CELL, INVALID_KEY, Candidates, CycleInputs, Nodes, PlanParams, vecK
from .reach import node_reach
from .rng import GOLDEN, pcg_hash
from .trig import wrap

KEY_OFFSET = wp.constant(1073741824)  # 2^30: cell indices of either sign as positive integers
U32_SIGN = wp.constant(wp.uint32(0x80000000))
U32_ONES = wp.constant(wp.uint32(0xFFFFFFFF))
U64_LOW = wp.constant(wp.uint64(0xFFFFFFFF))
I64_LOW = wp.constant(wp.int64(0xFFFFFFFF))
I64_SHIFT = wp.constant(wp.int64(32))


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
def step_size(layer: int, p: PlanParams) -> int:
    """Candidates per cycle in expansion step `layer`: A for each state layer `layer` can hold, at most
    min(N, A^layer) (one start state, each state's A successors). Twin: planner_warp.planner.step_sizes."""
    parents = int(1)
    for _ in range(layer):
        parents = parents * p.n_actions
        if parents >= p.budget:  # full from here on (after a few steps): N A
            return p.budget * p.n_actions
    return parents * p.n_actions


@wp.func
def sortable(v: float) -> wp.uint32:
    """The float's bits made monotone (flip all bits of negatives, set the sign bit of the others): unsigned
    order is the float order (the radix sort's own transform of float keys)."""
    b = wp.cast(v, wp.uint32)
    if (b & U32_SIGN) != wp.uint32(0):
        return U32_ONES ^ b
    return b | U32_SIGN


@wp.func
def ranked_value(v: float, i: int) -> wp.uint64:
    """(value, -index) as one unsigned 64-bit number whose order is the value's, ties to the lower index:
    sortable(value) in the high word, 0xFFFFFFFF - index in the low word."""
    return (wp.uint64(sortable(v)) << wp.uint64(32)) | (U64_LOW - wp.uint64(i))


@wp.func
def insert_cell(
    cand: Candidates,
    i: int,
    loc: int,
    b: int,
    p: PlanParams,
    layer: int,
    table_keys: wp.array(dtype=int),
    table_best: wp.array(dtype=wp.uint64),
):
    """Candidate i (unlabelled; candidate loc of cycle b) into the best-per-cell table: an open-addressing hash
    table (linear probing in cycle b's region, slots claimed by compare-and-swap) keeps per cell the atomic
    maximum of ranked_value, which is the same winner for any order of the threads; cand.slot gets i's slot.
    (No counter here: every thread of a step adding to one address serializes them; diversity_slots counts.)

    table_keys, table_best: (B slots,), slots a power of two per cycle, empty (-1, 0) between steps."""
    k = cell_key(cand.x[i], cand.y[i], cand.yaw[i], cand.v[i], p)
    n = table_keys.shape[0] / p.batch
    mask = n - 1
    base = b * n
    s = k & mask
    for _probe in range(n):
        prev = wp.atomic_cas(table_keys, base + s, EMPTY_CELL, k)
        if prev == EMPTY_CELL or prev == k:
            wp.atomic_max(table_best, base + s, ranked_value(cand.value[i], loc))
            cand.slot[i] = base + s
            return
        s = (s + 1) & mask


@wp.kernel(enable_backward=False)
def insert_cells(
    cand: Candidates,
    p: PlanParams,
    layer: int,
    table_keys: wp.array(dtype=int),
    table_best: wp.array(dtype=wp.uint64),
):
    """Best candidate per (x, y, yaw, v) cell without sorting (insert_cell for every unlabelled candidate). In a
    planning cycle the expansion kernel does the same at the end of each thread."""
    i = wp.tid()
    m = step_size(layer, p)
    b = i / m
    if cand.label[i] == 0:
        insert_cell(cand, i, i - b * m, b, p, layer, table_keys, table_best)


@wp.func
def cell_winner(cand: Candidates, table_best: wp.array(dtype=wp.uint64), i: int, p: PlanParams, layer: int) -> int:
    """2 when candidate i is its cell's best, 1 when it is another unlabelled one, 0 when it is labelled."""
    if cand.label[i] != 0:
        return 0
    m = step_size(layer, p)
    if table_best[cand.slot[i]] == ranked_value(cand.value[i], i - (i / m) * m):
        return 2
    return 1


@wp.kernel(enable_backward=False)
def winner_keys(
    cand: Candidates,
    table_best: wp.array(dtype=wp.uint64),
    layer: int,
    p: PlanParams,
    keys: wp.array(dtype=wp.uint64),
    order: wp.array(dtype=int),
):
    """keys = (cycle, -value) for the best candidate of each cell, (cycle, +BIG) for every other unlabelled one
    (sortable(key) in the low word), (cycle, all ones) for a labelled one; order = identity. A stable sort then
    lists cycle b's winners in value order (ties by index) first in order[b M_t : (b + 1) M_t], then the other
    unlabelled candidates, then the labelled ones, and diversity_slots counts both kinds where they end."""
    i = wp.tid()
    order[i] = i
    kind = cell_winner(cand, table_best, i, p, layer)
    low = U32_ONES
    if kind == 2:
        low = sortable(0.0 - cand.value[i])
    elif kind == 1:
        low = sortable(BIG)
    keys[i] = (wp.uint64(i / step_size(layer, p)) << wp.uint64(32)) | wp.uint64(low)


@wp.kernel(enable_backward=False)
def winner_flags(
    cand: Candidates,
    table_best: wp.array(dtype=wp.uint64),
    layer: int,
    p: PlanParams,
    flags: wp.array(dtype=wp.int64),
):
    """flags[i] = (1 if candidate i is its cell's best) << 32 | (1 if it is unlabelled): their exclusive prefix
    sums (one scan of 64-bit integers, where a vector's components would take a strided scan each) place every
    winner in one compact list (compact_winners) and count each cycle's winners (high word) and unlabelled
    candidates (low word; every batch holds fewer than 2^32 candidates)."""
    i = wp.tid()
    kind = cell_winner(cand, table_best, i, p, layer)
    flags[i] = (wp.int64(kind / 2) << I64_SHIFT) | wp.int64(wp.min(kind, 1))


@wp.func
def winners_of(v: wp.int64) -> int:
    """The high word of a packed winner_flags count (winners)."""
    return int(v >> I64_SHIFT)


@wp.func
def unlabelled_of(v: wp.int64) -> int:
    """The low word of a packed winner_flags count (unlabelled candidates)."""
    return int(v & I64_LOW)


@wp.kernel(enable_backward=False)
def compact_winners(
    cand: Candidates,
    flags: wp.array(dtype=wp.int64),
    prefix: wp.array(dtype=wp.int64),
    layer: int,
    p: PlanParams,
    room: int,
    keys: wp.array(dtype=wp.uint64),
    order: wp.array(dtype=int),
    start: wp.array(dtype=int),
    count: wp.array(dtype=int),
    n_valid: wp.array(dtype=int),
    overflow: wp.array(dtype=int),
):
    """After the exclusive prefix sums of winner_flags: start[b] = cycle b's first place in the compact list of all
    cycles' winners, count[b] its winners, n_valid[b H + layer] its unlabelled candidates. Where all winners fit
    in `room` places, each writes its winner_keys key and index at its place (in index order, so the stable sort
    of these `room` keys gives every cycle's winners in the order the sort of all candidates would) and the
    places after the last winner get keys that sort after every winner; overflow[layer] = 1 where they do not
    fit (the step then sorts all candidates, winner_keys)."""
    i = wp.tid()
    m = step_size(layer, p)
    b = i / m
    loc = i - b * m
    last = p.batch * m - 1
    total = winners_of(prefix[last]) + winners_of(flags[last])
    if i == 0:
        overflow[layer] = int(total > room)
    f = flags[i]
    q = prefix[i]
    at = winners_of(q)
    if loc == 0:
        start[b] = at
    if loc == m - 1:
        s = prefix[b * m]
        count[b] = at + winners_of(f) - winners_of(s)
        n_valid[b * p.horizon + layer] = unlabelled_of(q) + unlabelled_of(f) - unlabelled_of(s)
    if total <= room:
        if winners_of(f) == 1:
            keys[at] = (wp.uint64(b) << wp.uint64(32)) | wp.uint64(sortable(0.0 - cand.value[i]))
            order[at] = i
        if i >= total and i < room:
            keys[i] = wp.uint64(0xFFFFFFFFFFFFFFFF)
            order[i] = -1


@wp.func
def is_winner(key: wp.uint64) -> bool:
    """A winner_keys key of a cell's best candidate (the others' low words are sortable(BIG) or all ones)."""
    return (key & U64_LOW) < wp.uint64(sortable(BIG))


@wp.func
def is_labelled(key: wp.uint64) -> bool:
    """A winner_keys key of a labelled candidate."""
    return (key & U64_LOW) == U64_LOW


@wp.func
def winners_start(
    b: int, m: int, compact: int, overflow: wp.array(dtype=int), start: wp.array(dtype=int), layer: int
) -> int:
    """Where cycle b's winners begin in the value-sorted order: b M_t where the sort ordered all candidates,
    start[b] where it ordered the compact list of winners."""
    if compact == 1 and overflow[layer] == 0:
        return start[b]
    return b * m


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
    sorted_keys: wp.array(dtype=wp.uint64),
    win_order: wp.array(dtype=int),
    cand: Candidates,
    p: PlanParams,
    layer: int,
    pool: int,
    compact: int,
    overflow: wp.array(dtype=int),
    start: wp.array(dtype=int),
    count: wp.array(dtype=int),
    table: wp.array(dtype=int),
    keys: wp.array(dtype=int),
    pos: wp.array(dtype=int),
    table_keys: wp.array(dtype=int),
    table_best: wp.array(dtype=wp.uint64),
    n_win: wp.array(dtype=int),
    n_valid: wp.array(dtype=int),
):
    """For the first `pool` value-sorted winners of every cycle (launch dim B pool): a slot of the cycle's region
    of the diversity-cell hash table, one per distinct cell (slots claimed by compare-and-swap; the region's last
    slot is never used and marks "no winner"), as a short sort key (region base + slot); pos = the winner's
    place b pool + value rank. Which slot a cell gets depends on thread order, but only the grouping matters:
    ranks within a cell come from the stable sort, in value order. n_win[b] = cycle b's winners, at most pool.
    compact = 0 (a step with no more candidates than the pool): the sort ordered all candidates, cycle b's from
    b M_t, and n_win and n_valid[b H + layer] (its unlabelled candidates) are read where their runs end in the
    sorted keys, written by the run's last thread (no counter: every thread adding to one address serializes
    them). compact = 1: compact_winners counted both, and the sort ordered the compact list of winners (cycle
    b's from start[b]) unless overflow[layer] says it sorted all candidates.
    Also empties the slots of the best-per-cell table this step used, which winner_keys or winner_flags has read
    by now, so that the table starts empty at every step: the slot of the winner in place g of the compact list
    where it was sorted, else those of candidates g, g + B pool, ... of the B M_t."""
    g = wp.tid()
    b = g / pool
    r = g - b * pool
    m = step_size(layer, p)
    c = g
    if compact == 1 and overflow[layer] == 0:
        # every used slot holds exactly one winner, and the compact list holds every winner (B pool places, -1
        # after the last): this thread's place empties its winner's slot
        w = win_order[g]
        if w >= 0:
            table_keys[cand.slot[w]] = EMPTY_CELL
            table_best[cand.slot[w]] = wp.uint64(0)
        c = p.batch * m  # no pass over the candidates
    while c < p.batch * m:
        if cand.label[c] == 0:
            table_keys[cand.slot[c]] = EMPTY_CELL
            table_best[cand.slot[c]] = wp.uint64(0)
        if compact == 0:
            cb = c / m
            cr = c - cb * m
            if not is_labelled(sorted_keys[c]):
                if cr == m - 1:
                    n_valid[cb * p.horizon + layer] = m
                elif is_labelled(sorted_keys[c + 1]):
                    n_valid[cb * p.horizon + layer] = cr + 1
            elif cr == 0:
                n_valid[cb * p.horizon + layer] = 0
        c += p.batch * pool
    pos[g] = g
    n_div = table.shape[0] / p.batch
    last = n_div - 1
    base = b * n_div
    first = winners_start(b, m, compact, overflow, start, layer)
    won = bool(False)
    if compact == 1:
        won = r < count[b]
        if r == 0:
            n_win[b] = wp.min(count[b], pool)
    else:
        won = is_winner(sorted_keys[b * m + r])
        if won:
            if r == pool - 1:
                n_win[b] = pool
            elif not is_winner(sorted_keys[b * m + r + 1]):
                n_win[b] = r + 1
        elif r == 0:
            n_win[b] = 0
    if not won:
        keys[g] = base + last
        return
    i = win_order[first + r]
    k = diversity_key(cand.x[i], cand.y[i], cand.v[i], p)
    s = k & last
    if s == last:
        s = 0
    for _probe in range(last):
        prev = wp.atomic_cas(table, base + s, EMPTY_CELL, k)
        if prev == EMPTY_CELL or prev == k:
            keys[g] = base + s
            return
        s = s + 1
        if s == last:
            s = 0


@wp.func
def run_head(keys: wp.array(dtype=int), lo: int, q: int) -> int:
    """The first place in [lo, q] whose key is keys[q], the keys sorted ascending from lo on (a binary search:
    where the run of keys[q]'s cell begins)."""
    k = keys[q]
    hi = q
    while lo < hi:
        mid = (lo + hi) / 2
        if keys[mid] < k:
            lo = mid + 1
        else:
            hi = mid
    return lo


@wp.kernel(enable_backward=False)
def round_robin_ranks(
    keys: wp.array(dtype=int),
    pos: wp.array(dtype=int),
    win_order: wp.array(dtype=int),
    table: wp.array(dtype=int),
    last: int,
    layer: int,
    p: PlanParams,
    pool: int,
    rank_bits: int,
    compact: int,
    overflow: wp.array(dtype=int),
    start: wp.array(dtype=int),
    rr_keys: wp.array(dtype=int),
    rr_order: wp.array(dtype=int),
):
    """After the stable sort by slot (keys, each cycle's pool places in a block of its own): the rank of each
    winner within its diversity cell (0 = the cell's best; all rank bits set: no winner), its distance from
    where its cell's run begins (run_head), with the cycle's index above rank_bits, written in value order, so
    that one stable sort by these keys gives every cycle's cells' best first, then every second best, ..., each
    round in value order. Frees the table slots for the next step."""
    q = wp.tid()
    k = keys[q]
    g = pos[q]
    b = g / pool
    high = b << rank_bits
    if (k & last) != last:
        rr_order[g] = win_order[winners_start(b, step_size(layer, p), compact, overflow, start, layer) + g - b * pool]
        rr_keys[g] = high | (q - run_head(keys, b * pool, q))
        table[k] = EMPTY_CELL
    else:
        rr_order[g] = -1
        rr_keys[g] = high | ((1 << rank_bits) - 1)


@wp.kernel(enable_backward=False)
def gather_survivors(
    order: wp.array(dtype=int),
    n_win: wp.array(dtype=int),
    layer: int,
    p: PlanParams,
    pool: int,
    cand: Candidates,
    inp: CycleInputs,
    nodes: Nodes,
):
    """Keep the N best of every cycle b (launch dim B N): candidate order[b pool + r] becomes slot r of layer + 1
    (r < min(n_win[b], N)), with the vehicles its next transition may reach (reach.node_reach) unless layer + 1
    is the last."""
    g = wp.tid()
    b = g / p.budget
    r = g - b * p.budget
    n = wp.min(n_win[b], p.budget)
    nb = b * (p.horizon + 1)
    if r == 0:
        nodes.count[nb + layer + 1] = n
    if r >= n:
        return
    i = order[b * pool + r]
    dst = (nb + layer + 1) * p.budget + r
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
    if layer + 1 < p.horizon:
        nodes.reach[dst] = node_reach(
            cand.x[i], cand.y[i], cand.yaw[i], cand.v[i], cand.a[i], cand.delta[i], b, layer + 1, inp, p
        )


@wp.kernel(enable_backward=False)
def backtrack(nodes: Nodes, p: PlanParams, paths: wp.array2d(dtype=int)):
    """paths[b N + r, t] = slot in layer t of the node on cycle b's leaf r's path (t = 0 .. H), -1 for empty
    leaves."""
    g = wp.tid()
    b = g / p.budget
    r = g - b * p.budget
    horizon = p.horizon
    nb = b * (horizon + 1)
    if r >= nodes.count[nb + horizon]:
        for t in range(horizon + 1):
            paths[g, t] = -1
        return
    s = r
    for step in range(horizon):
        t = horizon - step
        paths[g, t] = s
        s = nodes.parent[(nb + t) * p.budget + s]
    paths[g, 0] = s


@wp.kernel(enable_backward=False)
def leaf_rows(
    nodes: Nodes, p: PlanParams, feat: wp.array(dtype=vecK), value: wp.array(dtype=float), dist: wp.array(dtype=float)
):
    """The leaf layer of every cycle b side by side: row b N + r = node r of cycle b's layer H (its features,
    value and projection distance), so one copy per array brings a batch's policy sets to the host."""
    g = wp.tid()
    b = g / p.budget
    src = (b * (p.horizon + 1) + p.horizon) * p.budget + g - b * p.budget
    feat[g] = nodes.feat[src]
    value[g] = nodes.value[src]
    dist[g] = nodes.dist[src]


@wp.kernel(enable_backward=False)
def selected_actions(
    nodes: Nodes, paths: wp.array2d(dtype=int), sel: wp.array(dtype=int), p: PlanParams, out: wp.array(dtype=wp.vec2)
):
    """out[b H + t - 1] = the action (a1, delta1) of transition t (1 .. H) on the path of cycle b's policy
    sel[b] (zeros where sel[b] < 0: no policy), so one copy brings a batch's selected policies to the host."""
    g = wp.tid()
    b = g / p.horizon
    t = g - b * p.horizon + 1
    s = sel[b]
    if s < 0:
        out[g] = wp.vec2(0.0, 0.0)
        return
    slot = paths[b * p.budget + s, t]
    out[g] = nodes.action[(b * (p.horizon + 1) + t) * p.budget + slot]
