"""The planner's kernels (method.md sections 1 to 5): action sampling fused with transition integration,
pruning by label, state-space cell and value, and backtracking.

One thread per (state, action); the actions of one state are neighbouring threads, so they read neighbouring
map cells. Features accumulate in registers; one record per transition is written.
Twin: planner_warp/reference.py."""

import warp as wp

from drive_irl.kernels.maps import sample_map, vec8h
from drive_irl.kernels.trig import sin_cos
from drive_irl.kernels.vehicle import bicycle_step, profile_speed, smoothstep, smoothstep_rate

vec12 = wp.types.vector(length=12, dtype=wp.float32)

INVALID_KEY = wp.constant(2147483647)
BIG = wp.constant(3.0e38)
LABEL_OFF_ROAD = wp.constant(1)
LABEL_DYNAMICS = wp.constant(2)
LABEL_COLLISION = wp.constant(4)
LABEL_RED_LIGHT = wp.constant(8)
LABEL_EMPTY = wp.constant(16)  # no parent behind this thread (fewer states than the budget)
PCG_MUL = wp.constant(wp.uint32(747796405))
PCG_INC = wp.constant(wp.uint32(2891336453))
PCG_OUT = wp.constant(wp.uint32(277803737))
GOLDEN = wp.constant(wp.uint32(2654435769))


@wp.struct
class PlanParams:
    """Scalars of one planner configuration (units as in drive_irl.config)."""

    big_t: float  # [s] transition length T
    inv_big_t: float  # 1 / T (the sub-step loop multiplies by reciprocals: IEEE division is slow on CUDA)
    n_sub: int  # sub-steps per transition
    dt: float  # [s] T / n_sub
    budget: int  # N
    n_lon: int
    n_lat: int
    n_actions: int  # n_lon * n_lat
    warp_lon: int  # stratum warp exponent (1: uniform strata; >1: strata dense near the anchor)
    warp_lat: int
    wheelbase: float  # [m]
    a_min: float  # [m/s^2] (negative)
    a_max: float
    dj: float  # [m/s^2] largest |a1 - a0| per transition (jerk limit)
    dd: float  # [rad] largest |delta1 - delta0| per transition (steering-rate limit)
    delta_max: float  # [rad]
    a_lat_max: float  # [m/s^2]
    a_fric: float  # [m/s^2]
    v_max: float  # [m/s]
    v_scale: float
    a_scale: float
    j_scale: float
    alat_scale: float
    jlat_scale: float
    v_creep: float
    inv_v_scale: float
    inv_a_scale: float
    inv_j_scale: float
    inv_alat_scale: float
    inv_jlat_scale: float
    inv_v_creep: float
    inv_wheelbase: float
    log_gamma: float  # ln(discount) per second
    log_alpha: float  # ln(projection discount) per second
    w_yaw: float  # [m / rad^2]
    stop_decel: float  # [m/s^2]
    stop_margin: float  # [m]
    j_max: float  # [m/s^3] largest longitudinal jerk (the sampler's S-curve peaks at it)
    map_ox: float
    map_oy: float
    map_inv_res: float
    inv_cx: float  # 1 / cell sizes
    inv_cy: float
    inv_cyaw: float
    inv_cv: float
    inv_div_xy: float  # 1 / diversity cell size [1/m] (0: one group, plain N best by value)
    inv_div_v: float  # 1 / diversity cell size in speed [s/m]
    diversity_pool: int  # the round-robin picks from the best diversity_pool x budget distinct cells
    seed: int


@wp.func
def pcg_hash(x: wp.uint32) -> wp.uint32:
    """PCG-RXS-M-XS 32-bit hash (counter-based random numbers; twin: reference.pcg_hash)."""
    state = x * PCG_MUL + PCG_INC
    word = ((state >> ((state >> wp.uint32(28)) + wp.uint32(4))) ^ state) * PCG_OUT
    return (word >> wp.uint32(22)) ^ word


@wp.func
def unit_float(h: wp.uint32) -> float:
    """[0, 1) from the top 24 bits (exact in float32)."""
    return float(h >> wp.uint32(8)) * 5.9604645e-08


@wp.func
def wrap(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    two_pi = 6.2831853
    return a - two_pi * wp.floor((a + 3.14159265) / two_pi)


@wp.func
def ordered_range(lo: float, hi: float) -> wp.vec2:
    """An empty range (lo > hi, when limits conflict) collapses to its midpoint."""
    if lo > hi:
        m = 0.5 * (lo + hi)
        return wp.vec2(m, m)
    return wp.vec2(lo, hi)


@wp.func
def target_speed(v_map: float, x: float, y: float, t_abs: float, stops: wp.array2d(dtype=float),
                 p: PlanParams) -> float:
    """Map target speed lowered before a red stop line to sqrt(2 b (d - margin)) (0 at the line)."""
    vt = v_map
    for s in range(stops.shape[0]):
        if t_abs >= stops[s, 5] and t_abs <= stops[s, 6]:
            rx = x - stops[s, 0]
            ry = y - stops[s, 1]
            along = rx * stops[s, 2] + ry * stops[s, 3]
            lat = wp.abs(-rx * stops[s, 3] + ry * stops[s, 2])
            if along < 0.0 and along > -100.0 and lat < stops[s, 4]:
                d = wp.max(-along - p.stop_margin, 0.0)
                vt = wp.min(vt, wp.sqrt(2.0 * p.stop_decel * d))
    return vt


@wp.func
def crosses_red(x0: float, y0: float, x1: float, y1: float, t_abs: float, stops: wp.array2d(dtype=float)) -> int:
    for s in range(stops.shape[0]):
        if t_abs >= stops[s, 5] and t_abs <= stops[s, 6]:
            a0 = (x0 - stops[s, 0]) * stops[s, 2] + (y0 - stops[s, 1]) * stops[s, 3]
            a1 = (x1 - stops[s, 0]) * stops[s, 2] + (y1 - stops[s, 1]) * stops[s, 3]
            lat = wp.abs(-(x1 - stops[s, 0]) * stops[s, 3] + (y1 - stops[s, 1]) * stops[s, 2])
            if a0 < 0.0 and a1 >= 0.0 and lat < stops[s, 4]:
                return 1
    return 0


@wp.func
def stop_bound(v: float, a: float, b: float, j: float) -> wp.vec2:
    """Shortest distance [m] and its time [s] to a standstill from speed v and acceleration a when the
    deceleration is at most b and the jerk at most j: a lower bound for every profile the sampler can draw."""
    if v <= 0.0:
        return wp.vec2(0.0, 0.0)
    tr = wp.max((a + b) / j, 0.0)
    t1 = (a + wp.sqrt(a * a + 2.0 * j * v)) / j
    if t1 <= tr:
        return wp.vec2(v * t1 + 0.5 * a * t1 * t1 - j * t1 * t1 * t1 / 6.0, t1)
    vr = v + a * tr - 0.5 * j * tr * tr
    sr = v * tr + 0.5 * a * tr * tr - j * tr * tr * tr / 6.0
    return wp.vec2(sr + vr * vr / (2.0 * b), tr + vr / b)


@wp.func
def cannot_stop_at_red(x: float, y: float, yaw: float, v: float, a: float, t_abs: float,
                       stops: wp.array2d(dtype=float), p: PlanParams) -> int:
    """1 when a red stop line lies ahead within the lower bound of the stopping distance (heading kept) and is
    still red when that stop would end: every continuation crosses it, so the state is pruned before it can
    win its cell over one that still stops."""
    for s in range(stops.shape[0]):
        if t_abs >= stops[s, 5] and t_abs <= stops[s, 6]:  # red now (the bound is only worked out then)
            rx = x - stops[s, 0]
            ry = y - stops[s, 1]
            along = rx * stops[s, 2] + ry * stops[s, 3]
            lat = wp.abs(-rx * stops[s, 3] + ry * stops[s, 2])
            if along < 0.0 and lat < stops[s, 4]:
                scy = sin_cos(yaw)
                ahead = scy[1] * stops[s, 2] + scy[0] * stops[s, 3]
                sb = stop_bound(v, a, -p.a_min, p.j_max)
                if ahead > 0.0 and sb[0] * ahead > -along and t_abs + sb[1] <= stops[s, 6]:
                    return 1
    return 0


@wp.func
def stratum_value(lo: float, hi: float, anchor: float, i: int, n: int, u: float, power: int) -> float:
    """Value of stratum i of n uniform strata over [lo, hi] with jitter u in [0, 1). Power > 1: a stratum that
    holds the anchor (its edges included) draws its value towards it: it picks the side of the anchor with a
    probability proportional to that side's length (as a uniform draw would), then lies t^power of that side
    away from the anchor (t uniform). Every stratum keeps its sample inside itself, so the coverage of the
    range is that of uniform strata (method.md section 2)."""
    if power <= 1:
        return lo + (float(i) + u) / float(n) * (hi - lo)
    w = (hi - lo) / float(n)
    a = lo + float(i) * w
    b = a + w
    if w <= 0.0 or anchor < a or anchor > b:
        return a + u * w
    left = anchor - a
    pl = left / w
    # the side of the anchor: (position t in it, signed length)
    t = (u - pl) / (1.0 - pl)
    side = b - anchor
    if u < pl:
        t = (pl - u) / pl
        side = -left
    tp = t
    for _k in range(power - 1):
        tp = tp * t
    return anchor + tp * side


@wp.func
def sample_action(v0: float, a0: float, d0: float, parent: int, action: int, layer: int, cycle: int,
                  p: PlanParams) -> wp.vec2:
    """End acceleration a1 [m/s^2] and wheel angle delta1 [rad] of action `action` of a state (v0, a0, d0):
    stratum (action / n_lat, action % n_lat) of the feasible box, with counter-based jitter
    (seed, cycle, layer, parent, action) inside the stratum (method.md section 2). Warped strata gather around
    a1 = 0 (steady speed) and delta1 = delta0 (steady curvature)."""
    h = pcg_hash(wp.uint32(p.seed) ^ pcg_hash(wp.uint32(cycle) ^ pcg_hash(
        wp.uint32(layer) ^ pcg_hash(wp.uint32(parent * p.n_actions + action)))))
    u_lon = unit_float(pcg_hash(h))
    u_lat = unit_float(pcg_hash(h ^ GOLDEN))
    i_lon = action / p.n_lat
    i_lat = action - i_lon * p.n_lat
    # jerk reach and the friction circle bound a1; wheel-angle, steering-rate and lateral-acceleration
    # limits bound delta1
    alat0 = v0 * v0 * wp.tan(d0) / p.wheelbase
    fr = wp.sqrt(wp.max(p.a_fric * p.a_fric - alat0 * alat0, 0.0))
    ar = ordered_range(wp.max(wp.max(p.a_min, a0 - p.dj), -fr), wp.min(wp.min(p.a_max, a0 + p.dj), fr))
    a1 = stratum_value(ar[0], ar[1], 0.0, i_lon, p.n_lon, u_lon, p.warp_lon)
    bound = wp.min(p.delta_max, wp.atan(p.wheelbase * p.a_lat_max / wp.max(v0 * v0, 1.0e-3)))
    dr = ordered_range(wp.max(-bound, d0 - p.dd), wp.min(bound, d0 + p.dd))
    d1 = stratum_value(dr[0], dr[1], d0, i_lat, p.n_lat, u_lat, p.warp_lat)
    return wp.vec2(a1, d1)


@wp.kernel(enable_backward=False)
def sample_actions(node_v: wp.array(dtype=float), node_a: wp.array(dtype=float), node_delta: wp.array(dtype=float),
                   node_count: wp.array(dtype=int), layer: int, dyn: wp.array(dtype=float), p: PlanParams,
                   c_action: wp.array(dtype=wp.vec2)):
    """Action sampling on its own (the expansion kernel fuses it; this one serves tests and benchmarks)."""
    tid = wp.tid()
    parent = tid / p.n_actions
    if parent >= node_count[layer]:
        return
    src = layer * p.budget + parent
    c_action[tid] = sample_action(node_v[src], node_a[src], node_delta[src], parent, tid - parent * p.n_actions,
                                  layer, int(dyn[1]), p)


@wp.kernel(enable_backward=False)
def expand(
    # parents: layer `layer` of the node arrays, (H+1) * N entries each
    node_x: wp.array(dtype=float), node_y: wp.array(dtype=float), node_yaw: wp.array(dtype=float),
    node_v: wp.array(dtype=float), node_a: wp.array(dtype=float), node_delta: wp.array(dtype=float),
    node_feat: wp.array(dtype=vec12), node_dist: wp.array(dtype=float), node_count: wp.array(dtype=int),
    layer: int, is_last: int,
    fmap: wp.array2d(dtype=vec8h), stops: wp.array2d(dtype=float),
    odo: wp.array(dtype=wp.vec3), weights: wp.array(dtype=float), dyn: wp.array(dtype=float),
    p: PlanParams,
    # candidates, one per (parent, action)
    c_x: wp.array(dtype=float), c_y: wp.array(dtype=float), c_yaw: wp.array(dtype=float),
    c_v: wp.array(dtype=float), c_a: wp.array(dtype=float), c_delta: wp.array(dtype=float),
    c_parent: wp.array(dtype=int), c_action: wp.array(dtype=wp.vec2), c_feat: wp.array(dtype=vec12),
    c_dist: wp.array(dtype=float), c_value: wp.array(dtype=float), c_label: wp.array(dtype=int),
):
    """Sample action (tid % A) of parent (tid / A) within its feasible bounds and integrate it.

    dyn = [t0 (scenario time of the cycle start, s), cycle index, has odometry (0/1)];
    odo: (H * n_sub,) odometry (x, y, yaw) at every sub-step time; weights: (K,) theta."""
    tid = wp.tid()
    parent = tid / p.n_actions
    action = tid - parent * p.n_actions
    if parent >= node_count[layer]:
        c_label[tid] = LABEL_EMPTY
        c_value[tid] = -BIG
        return
    src = layer * p.budget + parent
    x = node_x[src]
    y = node_y[src]
    yaw = node_yaw[src]
    v0 = node_v[src]
    a0 = node_a[src]
    d0 = node_delta[src]
    feat = node_feat[src]
    dist = node_dist[src]
    t0 = dyn[0]
    cycle = int(dyn[1])

    act = sample_action(v0, a0, d0, parent, action, layer, cycle, p)
    a1 = act[0]
    d1 = act[1]

    # --- integrate through the environment model ---------------------------------------------------------
    label = int(0)
    stopped = int(0)
    moved = int(0)
    v = v0
    a = a0
    d = d0
    cosd = float(1.0)
    t_layer = float(layer) * p.big_t
    # discounts gamma^t and alpha^t, advanced by one factor per sub-step
    disc = wp.exp(p.log_gamma * t_layer)
    disc_step = wp.exp(p.log_gamma * p.dt)
    pdisc = wp.exp(p.log_alpha * t_layer)
    pdisc_step = wp.exp(p.log_alpha * p.dt)
    for k in range(p.n_sub):
        tau_m = (float(k) + 0.5) * p.dt
        u_m = tau_m * p.inv_big_t
        v_m = float(0.0)
        if stopped == 0:
            v_m = wp.max(profile_speed(v0, a0, a1, p.big_t, tau_m, u_m), 0.0)
        if v_m > 0.0:
            moved = 1
        d_m = d0 + (d1 - d0) * smoothstep(u_m)
        xp = x
        yp = y
        q = bicycle_step(x, y, yaw, v_m, d_m, p.wheelbase, p.dt)
        x = q[0]
        y = q[1]
        yaw = q[2]
        tau = float(k + 1) * p.dt
        u = tau * p.inv_big_t
        v = profile_speed(v0, a0, a1, p.big_t, tau, u)
        j = (a1 - a0) * smoothstep_rate(u) * p.inv_big_t
        if stopped == 1 or v <= 0.0:
            stopped = 1
            v = 0.0
            a = 0.0
            j = 0.0
        else:
            a = a0 + (a1 - a0) * smoothstep(u)
        d = d0 + (d1 - d0) * smoothstep(u)
        d_rate = (d1 - d0) * smoothstep_rate(u) * p.inv_big_t
        t_rel = t_layer + tau
        t_abs = t0 + t_rel
        disc = disc * disc_step
        pdisc = pdisc * pdisc_step
        w = disc * p.dt
        m = sample_map(fmap, p.map_ox, p.map_oy, p.map_inv_res, x, y)
        vt = target_speed(m[6], x, y, t_abs, stops, p)
        scd = sin_cos(d)
        rc = 1.0 / scd[1]
        kappa = scd[0] * rc * p.inv_wheelbase
        alat = v * v * kappa
        jlat = 2.0 * v * a * kappa + v * v * d_rate * (rc * rc * p.inv_wheelbase)
        nrm = wp.max(wp.sqrt(m[3] * m[3] + m[4] * m[4]), 1.0e-6)
        scy = sin_cos(yaw)
        cosd = (scy[1] * m[3] + scy[0] * m[4]) / nrm
        ev = (v - vt) * p.inv_v_scale
        ea = a * p.inv_a_scale
        ej = j * p.inv_j_scale
        el = alat * p.inv_alat_scale
        ejl = jlat * p.inv_jlat_scale
        creep = float(0.0)
        if v > 1.0e-3 and v < p.v_creep:
            creep = 1.0 - v * p.inv_v_creep
        feat = feat + w * vec12(ev * ev, ea * ea, ej * ej, el * el, ejl * ejl, 0.0, creep,
                                m[0], m[1], m[2], 1.0 - cosd, m[5] * v * p.inv_v_scale)
        if m[7] < 0.5:
            label = label | LABEL_OFF_ROAD
        if m[7] < -0.25:
            label = label | LABEL_COLLISION
        if wp.abs(alat) > p.a_lat_max * 1.05 or v > p.v_max:
            label = label | LABEL_DYNAMICS
        if crosses_red(xp, yp, x, y, t_abs, stops) == 1:
            label = label | LABEL_RED_LIGHT
        if dyn[2] > 0.5:
            o = odo[layer * p.n_sub + k]
            ex = x - o[0]
            ey = y - o[1]
            dy = wrap(yaw - o[2])
            dist += pdisc * (wp.sqrt(ex * ex + ey * ey) + p.w_yaw * dy * dy) * p.dt
    if is_last == 1:
        feat[5] = feat[5] + disc * (1.0 - cosd)
    a_end = a1
    if stopped == 1:
        a_end = 0.0
    if moved == 0:
        # No steering at standstill: no feature sees it (every lateral term scales with v), so the wheel would
        # wander while the car waits and turn it off its lane when it starts again.
        d1 = d0
    if cannot_stop_at_red(x, y, yaw, v, a_end, t0 + t_layer + p.big_t, stops, p) == 1:
        label = label | LABEL_RED_LIGHT
    c_x[tid] = x
    c_y[tid] = y
    c_yaw[tid] = yaw
    c_v[tid] = v
    c_a[tid] = a_end
    c_delta[tid] = d1
    c_parent[tid] = parent
    c_action[tid] = wp.vec2(a1, d1)
    c_feat[tid] = feat
    c_dist[tid] = dist
    val = float(0.0)
    for i in range(12):
        val -= weights[i] * feat[i]
    c_value[tid] = val
    c_label[tid] = label


@wp.func
def cell_key(x: float, y: float, yaw: float, v: float, p: PlanParams) -> int:
    """Hash of the quantized (x, y, yaw, v) cell as a non-negative int32 below INVALID_KEY."""
    ix = int(wp.floor(x * p.inv_cx)) + 1073741824
    iy = int(wp.floor(y * p.inv_cy)) + 1073741824
    iw = int(wp.floor(wrap(yaw) * p.inv_cyaw)) + 1073741824
    iv = int(wp.floor(v * p.inv_cv)) + 1073741824
    h = pcg_hash(wp.uint32(ix) ^ pcg_hash(wp.uint32(iy) ^ pcg_hash(wp.uint32(iw) ^ pcg_hash(wp.uint32(iv)))))
    k = int(h >> wp.uint32(1))
    if k == INVALID_KEY:
        k = INVALID_KEY - 1
    return k


EMPTY_CELL = wp.constant(-1)


@wp.func
def ranked_value(v: float, i: int) -> wp.uint64:
    """(value, -index) as one unsigned 64-bit number whose order is the value's, ties to the lower index:
    the float's bits made monotone (flip all bits of negatives, set the sign bit of the others) in the high
    word, 0xFFFFFFFF - index in the low word."""
    b = wp.cast(v, wp.uint32)
    if (b & wp.uint32(0x80000000)) != wp.uint32(0):
        b = wp.uint32(0xFFFFFFFF) ^ b
    else:
        b = b | wp.uint32(0x80000000)
    return (wp.uint64(b) << wp.uint64(32)) | (wp.uint64(0xFFFFFFFF) - wp.uint64(i))


@wp.kernel(enable_backward=False)
def insert_cells(c_x: wp.array(dtype=float), c_y: wp.array(dtype=float), c_yaw: wp.array(dtype=float),
                 c_v: wp.array(dtype=float), c_value: wp.array(dtype=float), c_label: wp.array(dtype=int),
                 p: PlanParams, table_keys: wp.array(dtype=int), table_best: wp.array(dtype=wp.uint64),
                 c_slot: wp.array(dtype=int), n_valid: wp.array(dtype=int), layer: int, n_win: wp.array(dtype=int)):
    """Best candidate per (x, y, yaw, v) cell without sorting: an open-addressing hash table (linear probing,
    slots claimed by compare-and-swap) keeps per cell the atomic maximum of ranked_value, which is the same
    winner for any order of the threads. n_valid[layer] counts the unlabelled candidates; n_win is reset."""
    i = wp.tid()
    if i == 0:
        n_win[0] = 0
    if c_label[i] != 0:
        return
    wp.atomic_add(n_valid, layer, 1)
    k = cell_key(c_x[i], c_y[i], c_yaw[i], c_v[i], p)
    mask = table_keys.shape[0] - 1
    s = k & mask
    for _probe in range(table_keys.shape[0]):
        prev = wp.atomic_cas(table_keys, s, EMPTY_CELL, k)
        if prev == EMPTY_CELL or prev == k:
            wp.atomic_max(table_best, s, ranked_value(c_value[i], i))
            c_slot[i] = s
            return
        s = (s + 1) & mask


@wp.kernel(enable_backward=False)
def winner_keys(c_value: wp.array(dtype=float), c_label: wp.array(dtype=int), c_slot: wp.array(dtype=int),
                table_best: wp.array(dtype=wp.uint64), keys: wp.array(dtype=float), order: wp.array(dtype=int),
                n_win: wp.array(dtype=int)):
    """keys = -value for the best candidate of each cell, +BIG for every other; order = identity. A stable sort
    then lists the winners in value order (ties by index) in order[0 : n_win]."""
    i = wp.tid()
    order[i] = i
    keys[i] = BIG
    if c_label[i] == 0:
        if table_best[c_slot[i]] == ranked_value(c_value[i], i):
            keys[i] = 0.0 - c_value[i]
            wp.atomic_add(n_win, 0, 1)


@wp.kernel(enable_backward=False)
def clear_cells(c_label: wp.array(dtype=int), c_slot: wp.array(dtype=int), table_keys: wp.array(dtype=int),
                table_best: wp.array(dtype=wp.uint64)):
    """Empty the slots this step used (the table starts empty at every step)."""
    i = wp.tid()
    if c_label[i] == 0:
        table_keys[c_slot[i]] = EMPTY_CELL
        table_best[c_slot[i]] = wp.uint64(0)


@wp.func
def diversity_key(x: float, y: float, v: float, p: PlanParams) -> int:
    """Hash of the diversity cell (coarse x, y, v) as a non-negative int32 (twin: reference.coarse_keys)."""
    ix = int(wp.floor(x * p.inv_div_xy)) + 1073741824
    iy = int(wp.floor(y * p.inv_div_xy)) + 1073741824
    iv = int(wp.floor(v * p.inv_div_v)) + 1073741824
    h = pcg_hash(wp.uint32(ix) ^ pcg_hash(wp.uint32(iy) ^ pcg_hash(wp.uint32(iv) ^ GOLDEN)))
    k = int(h >> wp.uint32(1))
    if k == INVALID_KEY:
        k = INVALID_KEY - 1
    return k


@wp.kernel(enable_backward=False)
def diversity_slots(n_win: wp.array(dtype=int), win_order: wp.array(dtype=int), c_x: wp.array(dtype=float),
                    c_y: wp.array(dtype=float), c_v: wp.array(dtype=float), p: PlanParams,
                    table: wp.array(dtype=int), keys: wp.array(dtype=int), pos: wp.array(dtype=int)):
    """For the first `pool` value-sorted winners (launch dim): a slot of the diversity-cell hash table, one per
    distinct cell (slots claimed by compare-and-swap; the last slot is never used and marks "no winner"), as a
    short sort key; pos = value rank. Which slot a cell gets depends on thread order, but only the grouping
    matters: ranks within a cell come from the stable sort, in value order."""
    r = wp.tid()
    pos[r] = r
    last = table.shape[0] - 1
    if r >= n_win[0]:
        keys[r] = last
        return
    i = win_order[r]
    k = diversity_key(c_x[i], c_y[i], c_v[i], p)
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
def diversity_heads(keys: wp.array(dtype=int), run_start: wp.array(dtype=int), last: int):
    """After the stable sort by slot: the first position of every cell's run, by slot."""
    q = wp.tid()
    k = keys[q]
    if k != last:
        if q == 0:
            run_start[k] = q
        elif keys[q - 1] != k:
            run_start[k] = q


@wp.kernel(enable_backward=False)
def round_robin_ranks(keys: wp.array(dtype=int), pos: wp.array(dtype=int), run_start: wp.array(dtype=int),
                      win_order: wp.array(dtype=int), table: wp.array(dtype=int), last: int, no_rank: int,
                      rr_keys: wp.array(dtype=int), rr_order: wp.array(dtype=int)):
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
    win_order: wp.array(dtype=int), n_win: wp.array(dtype=int), layer: int, budget: int,
    c_x: wp.array(dtype=float), c_y: wp.array(dtype=float), c_yaw: wp.array(dtype=float),
    c_v: wp.array(dtype=float), c_a: wp.array(dtype=float), c_delta: wp.array(dtype=float),
    c_parent: wp.array(dtype=int), c_action: wp.array(dtype=wp.vec2), c_feat: wp.array(dtype=vec12),
    c_dist: wp.array(dtype=float), c_value: wp.array(dtype=float),
    node_x: wp.array(dtype=float), node_y: wp.array(dtype=float), node_yaw: wp.array(dtype=float),
    node_v: wp.array(dtype=float), node_a: wp.array(dtype=float), node_delta: wp.array(dtype=float),
    node_parent: wp.array(dtype=int), node_action: wp.array(dtype=wp.vec2), node_feat: wp.array(dtype=vec12),
    node_dist: wp.array(dtype=float), node_value: wp.array(dtype=float), node_count: wp.array(dtype=int),
):
    """Keep the `budget` best cells: rank r of the value-sorted winners becomes slot r of layer + 1."""
    r = wp.tid()
    n = wp.min(n_win[0], budget)
    if r == 0:
        node_count[layer + 1] = n
    if r >= n:
        return
    i = win_order[r]
    dst = (layer + 1) * budget + r
    node_x[dst] = c_x[i]
    node_y[dst] = c_y[i]
    node_yaw[dst] = c_yaw[i]
    node_v[dst] = c_v[i]
    node_a[dst] = c_a[i]
    node_delta[dst] = c_delta[i]
    node_parent[dst] = c_parent[i]
    node_action[dst] = c_action[i]
    node_feat[dst] = c_feat[i]
    node_dist[dst] = c_dist[i]
    node_value[dst] = c_value[i]


@wp.kernel(enable_backward=False)
def load_inputs(packed: wp.array(dtype=float), n_odo: int,
                node_x: wp.array(dtype=float), node_y: wp.array(dtype=float), node_yaw: wp.array(dtype=float),
                node_v: wp.array(dtype=float), node_a: wp.array(dtype=float), node_delta: wp.array(dtype=float),
                node_feat: wp.array(dtype=vec12), node_dist: wp.array(dtype=float), node_count: wp.array(dtype=int),
                weights: wp.array(dtype=float), dyn: wp.array(dtype=float), odo: wp.array(dtype=wp.vec3)):
    """Unpack one host upload: [start (6), weights (12), dyn (3), odometry (n_odo x 3)] (part of the graph)."""
    i = wp.tid()
    if i == 0:
        node_x[0] = packed[0]
        node_y[0] = packed[1]
        node_yaw[0] = packed[2]
        node_v[0] = wp.max(packed[3], 0.0)
        node_a[0] = packed[4]
        node_delta[0] = packed[5]
        node_feat[0] = vec12()
        node_dist[0] = 0.0
        node_count[0] = 1
        for k in range(3):
            dyn[k] = packed[18 + k]
    if i < 12:
        weights[i] = packed[6 + i]
    if i < n_odo:
        o = 21 + 3 * i
        odo[i] = wp.vec3(packed[o], packed[o + 1], packed[o + 2])


@wp.kernel(enable_backward=False)
def zero_int(a: wp.array(dtype=int)):
    a[wp.tid()] = 0


@wp.kernel(enable_backward=False)
def backtrack(node_parent: wp.array(dtype=int), node_count: wp.array(dtype=int), horizon: int, budget: int,
              paths: wp.array2d(dtype=int)):
    """paths[r, t] = slot in layer t of the node on leaf r's path (t = 0 .. H), -1 for empty leaves."""
    r = wp.tid()
    if r >= node_count[horizon]:
        for t in range(horizon + 1):
            paths[r, t] = -1
        return
    s = r
    for step in range(horizon):
        t = horizon - step
        paths[r, t] = s
        s = node_parent[t * budget + s]
    paths[r, 0] = s
