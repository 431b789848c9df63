"""Expansion (method.md sections 1, 3 and 5): one thread per (state, action) samples the action, integrates it
through the environment model and accumulates features, labels and the projection distance in registers; one
record per transition is written. Twin: planner_warp/reference/expansion.py."""

import warp as wp

from .layout import (
    BIG,
    CH_CONFLICT,
    CH_COS,
    CH_CURB,
    CH_CURVE,
    CH_DRIVABLE,
    CH_LANE_CENTER,
    CH_LANE_COST,
    CH_LANE_OFFSET,
    CH_SIN,
    CH_SPEED_LIMIT,
    CH_TARGET_SPEED,
    DYN_CYCLE,
    DYN_HAS_ODOMETRY,
    DYN_MAP,
    DYN_N_VEHICLES,
    DYN_T0,
    F_ACCELERATION_LAT,
    F_ACCELERATION_LON,
    F_CLOSING_AHEAD,
    F_CONFLICT,
    F_CREEPING,
    F_CURB,
    F_CURVE_INSIDE,
    F_CURVE_OUTSIDE,
    F_DIRECTION,
    F_END_DIRECTION,
    F_HEADWAY_AHEAD,
    F_HEADWAY_BEHIND,
    F_JERK_LAT,
    F_JERK_LON,
    F_LANE_CENTER,
    F_LANE_COST,
    F_OFFSET_LEFT,
    F_OFFSET_RIGHT,
    F_OFFSET_SQ,
    F_SPEED_RATIO,
    F_SPEED_SHORTFALL,
    F_VELOCITY_DEVIATION,
    LABEL_COLLISION,
    LABEL_DYNAMICS,
    LABEL_EMPTY,
    LABEL_OFF_ROAD,
    LABEL_RED_LIGHT,
    LABEL_VEHICLE,
    N_DYN,
    S_COS,
    S_HALF,
    S_RED_END,
    S_RED_START,
    S_SIN,
    S_X,
    S_Y,
    V_HALF_LENGTH,
    V_HALF_WIDTH,
    V_OTHER_LANE,
    Candidates,
    CycleInputs,
    K,
    Nodes,
    PlanParams,
    vecK,
)
from .maps import sample_map
from .pruning import insert_cell, step_size
from .sampling import sample_action
from .trig import sin_cos, wrap
from .vehicle import bicycle_step, profile_speed, smoothstep, smoothstep_rate


@wp.func
def red_rows(t_lo: float, t_hi: float, stops: wp.array2d(dtype=float)) -> wp.uint32:
    """Bit s set for each stop-line row s below 32 that is red at some time within [t_lo, t_hi] [s]: the rows a
    transition within that window looks at (next_row), the others being green throughout."""
    mask = wp.uint32(0)
    for s in range(wp.min(stops.shape[0], 32)):
        if stops[s, S_RED_START] <= t_hi and stops[s, S_RED_END] >= t_lo:
            mask = mask | (wp.uint32(1) << wp.uint32(s))
    return mask


@wp.func
def next_row(red: wp.uint32, s: int, n: int) -> int:
    """The stop-line row after row s (-1: the first) that may be red: the next bit of red (rows below 32), then
    every row from 32 on; n when none is left."""
    j = s + 1
    if j < 32:
        rest = red >> wp.uint32(j)
        if rest != wp.uint32(0):
            return j + int(wp.bit_count((rest & (rest ^ (rest - wp.uint32(1)))) - wp.uint32(1)))
        j = 32
    return wp.min(j, n)


@wp.func
def stop_speed(
    x: float, y: float, t_abs: float, stops: wp.array2d(dtype=float), red: wp.uint32, p: PlanParams
) -> float:
    """The speed [m/s] a red stop line ahead allows, sqrt(2 b (d - margin)) (0 at the line); BIG where none.
    red: the rows that may be red (red_rows)."""
    vt = BIG
    n = stops.shape[0]
    s = next_row(red, -1, n)
    while s < n:
        if t_abs >= stops[s, S_RED_START] and t_abs <= stops[s, S_RED_END]:
            rx = x - stops[s, S_X]
            ry = y - stops[s, S_Y]
            along = rx * stops[s, S_COS] + ry * stops[s, S_SIN]
            lat = wp.abs(-rx * stops[s, S_SIN] + ry * stops[s, S_COS])
            if along < 0.0 and along > -100.0 and lat < stops[s, S_HALF]:
                d = wp.max(-along - p.stop_margin, 0.0)
                vt = wp.min(vt, wp.sqrt(2.0 * p.stop_decel * d))
        s = next_row(red, s, n)
    return vt


@wp.func
def crosses_red(
    x0: float, y0: float, x1: float, y1: float, t_abs: float, stops: wp.array2d(dtype=float), red: wp.uint32
) -> int:
    """1 when the step (x0, y0) -> (x1, y1) [m] crosses a stop line that is red at t_abs [s] (red: red_rows)."""
    n = stops.shape[0]
    s = next_row(red, -1, n)
    while s < n:
        if t_abs >= stops[s, S_RED_START] and t_abs <= stops[s, S_RED_END]:
            a0 = (x0 - stops[s, S_X]) * stops[s, S_COS] + (y0 - stops[s, S_Y]) * stops[s, S_SIN]
            a1 = (x1 - stops[s, S_X]) * stops[s, S_COS] + (y1 - stops[s, S_Y]) * stops[s, S_SIN]
            lat = wp.abs(-(x1 - stops[s, S_X]) * stops[s, S_SIN] + (y1 - stops[s, S_Y]) * stops[s, S_COS])
            if a0 < 0.0 and a1 >= 0.0 and lat < stops[s, S_HALF]:
                return 1
        s = next_row(red, s, n)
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
def cannot_stop_at_red(
    x: float, y: float, yaw: float, v: float, a: float, t_abs: float, stops: wp.array2d(dtype=float), p: PlanParams
) -> int:
    """1 when a red stop line lies ahead within the lower bound of the stopping distance (heading kept) and is
    still red when that stop would end: every continuation crosses it, so the state is pruned before it can
    win its cell over one that still stops."""
    for s in range(stops.shape[0]):
        if t_abs >= stops[s, S_RED_START] and t_abs <= stops[s, S_RED_END]:  # red now (only then the bound)
            rx = x - stops[s, S_X]
            ry = y - stops[s, S_Y]
            along = rx * stops[s, S_COS] + ry * stops[s, S_SIN]
            lat = wp.abs(-rx * stops[s, S_SIN] + ry * stops[s, S_COS])
            if along < 0.0 and lat < stops[s, S_HALF]:
                scy = sin_cos(yaw)
                ahead = scy[1] * stops[s, S_COS] + scy[0] * stops[s, S_SIN]
                sb = stop_bound(v, a, -p.a_min, p.j_max)
                if ahead > 0.0 and sb[0] * ahead > -along and t_abs + sb[1] <= stops[s, S_RED_END]:
                    return 1
    return 0


@wp.func
def boxes_overlap(
    ax: float,
    ay: float,
    ac: float,
    a_s: float,
    ahl: float,
    ahw: float,
    bx: float,
    by: float,
    bc: float,
    bs: float,
    bhl: float,
    bhw: float,
) -> int:
    """1 when two oriented boxes (centre [m], cos and sin of the heading, half length and width [m]) overlap:
    no separating axis among the four edge normals. Twin: drive_irl.world.traffic.boxes_overlap."""
    dx = bx - ax
    dy = by - ay
    c = wp.abs(ac * bc + a_s * bs)
    s = wp.abs(a_s * bc - ac * bs)
    if wp.abs(dx * ac + dy * a_s) > ahl + bhl * c + bhw * s:
        return 0
    if wp.abs(-dx * a_s + dy * ac) > ahw + bhl * s + bhw * c:
        return 0
    if wp.abs(dx * bc + dy * bs) > bhl + ahl * c + ahw * s:
        return 0
    if wp.abs(-dx * bs + dy * bc) > bhw + ahl * s + ahw * c:
        return 0
    return 1


@wp.func
def traffic_terms(
    x: float,
    y: float,
    cy: float,
    sy: float,
    v: float,
    b: int,
    step: int,
    n_veh: int,
    vmask: wp.uint32,
    inp: CycleInputs,
    p: PlanParams,
) -> wp.vec4:
    """At one sub-step of the ego (centre x, y [m], heading cos cy and sin sy, speed v [m/s]): the integrands of
    headway_ahead, closing_ahead and headway_behind, and 1 in the last component when a vehicle's box overlaps
    the ego's, both grown by the margin, unless it is a follower (its centre behind the ego's rear and in the
    ego's corridor at the cycle start). b: the cycle of the batch, step: the sub-step of the cycle; vmask: the
    vehicles below 32 to look at (Nodes.reach: the others cannot count in this transition), in order,
    then every vehicle from 32 on. Twin: planner_warp/reference/expansion.traffic_terms."""
    gap_ahead = BIG
    v_ahead = float(0.0)
    gap_behind = BIG
    v_behind = float(0.0)
    hit = float(0.0)
    ehl = p.ego_half_length
    ehw = p.ego_half_width
    row = (b * p.horizon * p.n_sub + step) * p.n_veh
    mm = vmask
    rest = int(32)
    while True:
        i = int(-1)
        if mm != wp.uint32(0):
            low = mm & (mm ^ (mm - wp.uint32(1)))  # the lowest bit left
            i = int(wp.bit_count(low - wp.uint32(1)))
            mm = mm ^ low
        elif rest < n_veh:
            i = rest
            rest += 1
        if i < 0:
            break
        # one read per vehicle and sub-step; the rest only for a vehicle within the lateral reach (veh_near)
        near = inp.veh_near[row + i]
        if near[2] < 0.0:
            continue
        rx = near[0] - x
        ry = near[1] - y
        lat = -rx * sy + ry * cy
        if wp.abs(lat) >= near[2]:
            continue
        vi = inp.veh_speed[row + i]
        q = inp.veh_pose[row + i]
        size = inp.veh_size[b * p.n_veh + i]
        hl = size[V_HALF_LENGTH]
        hw = size[V_HALF_WIDTH]
        along = rx * cy + ry * sy
        reach = ehl + ehw + hl + hw + 2.0 * p.veh_margin
        # with ignore_followers a follower (behind the ego's rear, in its corridor at the cycle start) does
        # not label: replayed, it cannot react to the ego braking; one the ego cuts in front of does
        behind = p.ignore_followers == 1 and along <= -ehl and size[V_OTHER_LANE] < 0.5
        if (not behind) and wp.abs(along) < reach and wp.abs(lat) < reach:
            m = p.veh_margin
            if boxes_overlap(x, y, cy, sy, ehl + m, ehw + m, q[0], q[1], q[2], q[3], hl + m, hw + m) == 1:
                hit = 1.0
        if wp.abs(lat) < ehw + hw + p.corridor:
            v_along = vi * (q[2] * cy + q[3] * sy)
            if along > 0.0:
                gap = along - ehl - hl
                if gap < gap_ahead:
                    gap_ahead = gap
                    v_ahead = v_along
            elif size[V_OTHER_LANE] > 0.5:
                gap = -along - ehl - hl
                if gap < gap_behind:
                    gap_behind = gap
                    v_behind = v_along
    out = wp.vec4(0.0, 0.0, 0.0, hit)
    if gap_ahead < BIG:
        g = wp.max(gap_ahead, 0.0)
        out[0] = wp.exp(-g / wp.max(v, 0.1) * p.inv_headway)
        closing = v - v_ahead
        if closing > 0.0:
            out[1] = wp.min(p.ttc * closing / wp.max(g, 0.1), 1.0)
    if gap_behind < BIG:
        out[2] = wp.exp(-wp.max(gap_behind, 0.0) / wp.max(v_behind, 0.1) * p.inv_headway)
    return out


@wp.kernel(enable_backward=False)
def expand(
    nodes: Nodes,
    layer: int,
    is_last: int,
    inp: CycleInputs,
    p: PlanParams,
    insert: int,
    cand: Candidates,
    table_keys: wp.array(dtype=int),
    table_best: wp.array(dtype=wp.uint64),
):
    """Sample action (loc % A) of parent (loc / A) of layer `layer` of cycle b = tid / M_t (loc = tid - b M_t)
    within its feasible bounds, integrate it over n_sub sub-steps and write candidate tid. is_last: 1 in the last
    step (adds the end-of-policy terms). insert: 1 in a planning cycle, where each thread then enters its
    candidate into the best-per-cell table (kernels.pruning.insert_cell, the first pruning stage), so pruning
    needs no pass of its own for it; 0 leaves the table alone (the expansion timed or tested by itself)."""
    tid = wp.tid()
    m_t = step_size(layer, p)
    b = tid / m_t
    loc = tid - b * m_t
    parent = loc / p.n_actions
    action = loc - parent * p.n_actions
    nb = b * (p.horizon + 1)
    if parent >= nodes.count[nb + layer]:
        cand.label[tid] = LABEL_EMPTY
        cand.value[tid] = -BIG
        return
    src = (nb + layer) * p.budget + parent
    x = nodes.x[src]
    y = nodes.y[src]
    yaw = nodes.yaw[src]
    v0 = nodes.v[src]
    a0 = nodes.a[src]
    d0 = nodes.delta[src]
    feat = nodes.feat[src]
    dist = nodes.dist[src]
    dyn = b * N_DYN
    t0 = inp.dyn[dyn + DYN_T0]
    cycle = int(inp.dyn[dyn + DYN_CYCLE])
    has_odo = inp.dyn[dyn + DYN_HAS_ODOMETRY] > 0.5
    n_veh = int(inp.dyn[dyn + DYN_N_VEHICLES])
    window = int(inp.dyn[dyn + DYN_MAP])
    fmap = inp.fmap[window]
    map_nx = inp.dims[window][0]
    map_ny = inp.dims[window][1]
    stops = inp.stops[b]

    act = sample_action(v0, a0, d0, parent, action, layer, cycle, p)
    a1 = act[0]
    d1 = act[1]
    vmask = wp.uint32(0)
    if n_veh > 0:
        vmask = nodes.reach[src]  # the vehicles any action of this state may reach (kernels/reach.py)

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
    # the stop-line rows red at some sub-step of this transition (its times lie within one sub-step of it)
    red = red_rows(t0 + t_layer - p.dt, t0 + t_layer + p.big_t + p.dt, stops)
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
        t_abs = t0 + (t_layer + tau)
        disc = disc * disc_step
        pdisc = pdisc * pdisc_step
        w = disc * p.dt
        m = sample_map(fmap, map_nx, map_ny, p.map_ox, p.map_oy, p.map_inv_res, x, y)
        v_stop = stop_speed(x, y, t_abs, stops, red, p)
        vt = wp.min(m[CH_TARGET_SPEED], v_stop)
        r = v / wp.max(wp.min(m[CH_SPEED_LIMIT], v_stop), p.v_creep)
        s_off = m[CH_LANE_OFFSET]
        c_off = m[CH_CURVE]
        scd = sin_cos(d)
        rc = 1.0 / scd[1]
        kappa = scd[0] * rc * p.inv_wheelbase
        alat = v * v * kappa
        jlat = 2.0 * v * a * kappa + v * v * d_rate * (rc * rc * p.inv_wheelbase)
        nrm = wp.max(wp.sqrt(m[CH_COS] * m[CH_COS] + m[CH_SIN] * m[CH_SIN]), 1.0e-6)
        scy = sin_cos(yaw)
        cosd = (scy[1] * m[CH_COS] + scy[0] * m[CH_SIN]) / nrm
        ev = (v - vt) * p.inv_v_scale
        ea = a * p.inv_a_scale
        ej = j * p.inv_j_scale
        el = alat * p.inv_alat_scale
        ejl = jlat * p.inv_jlat_scale
        creep = float(0.0)
        if v > 1.0e-3 and v < p.v_creep:
            creep = 1.0 - v * p.inv_v_creep
        # the per-sub-step integrands, by feature (drive_irl.layout.FEATURES); end-of-policy ones stay 0 here
        inc = vecK()
        inc[F_VELOCITY_DEVIATION] = ev * ev
        inc[F_ACCELERATION_LON] = ea * ea
        inc[F_JERK_LON] = ej * ej
        inc[F_ACCELERATION_LAT] = el * el
        inc[F_JERK_LAT] = ejl * ejl
        inc[F_CREEPING] = creep
        inc[F_LANE_CENTER] = m[CH_LANE_CENTER]
        inc[F_CURB] = m[CH_CURB]
        inc[F_LANE_COST] = m[CH_LANE_COST]
        inc[F_DIRECTION] = 1.0 - cosd
        inc[F_CONFLICT] = m[CH_CONFLICT] * v * p.inv_v_scale
        inc[F_SPEED_RATIO] = r * r
        inc[F_SPEED_SHORTFALL] = wp.max(p.r_max - r, 0.0) * p.inv_r_max
        inc[F_OFFSET_SQ] = m[CH_LANE_CENTER] * m[CH_LANE_CENTER]
        inc[F_OFFSET_LEFT] = 0.5 * (1.0 + s_off)
        inc[F_OFFSET_RIGHT] = 0.5 * (1.0 - s_off)
        inc[F_CURVE_INSIDE] = 0.5 * (wp.abs(c_off) + s_off * c_off)
        inc[F_CURVE_OUTSIDE] = 0.5 * (wp.abs(c_off) - s_off * c_off)
        if n_veh > 0:
            tr = traffic_terms(x, y, scy[1], scy[0], v, b, layer * p.n_sub + k, n_veh, vmask, inp, p)
            inc[F_HEADWAY_AHEAD] = tr[0]
            inc[F_CLOSING_AHEAD] = tr[1]
            inc[F_HEADWAY_BEHIND] = tr[2]
            if tr[3] > 0.5:
                label = label | LABEL_VEHICLE
        feat = feat + w * inc
        if m[CH_DRIVABLE] < 0.5:
            label = label | LABEL_OFF_ROAD
        if m[CH_DRIVABLE] < -0.25:
            label = label | LABEL_COLLISION
        if wp.abs(alat) > p.a_lat_max * 1.05 or v > p.v_max:
            label = label | LABEL_DYNAMICS
        if crosses_red(xp, yp, x, y, t_abs, stops, red) == 1:
            label = label | LABEL_RED_LIGHT
        if has_odo:
            o = inp.odo[(b * p.horizon + layer) * p.n_sub + k]
            ex = x - o[0]
            ey = y - o[1]
            dy = wrap(yaw - o[2])
            dist += pdisc * (wp.sqrt(ex * ex + ey * ey) + p.w_yaw * dy * dy) * p.dt
    if is_last == 1:
        feat[F_END_DIRECTION] = feat[F_END_DIRECTION] + disc * (1.0 - cosd)
    a_end = a1
    if stopped == 1:
        a_end = 0.0
    if moved == 0:
        # No steering at standstill: no feature sees it (every lateral term scales with v), so the wheel would
        # wander while the car waits and turn it off its lane when it starts again.
        d1 = d0
    if cannot_stop_at_red(x, y, yaw, v, a_end, t0 + t_layer + p.big_t, stops, p) == 1:
        label = label | LABEL_RED_LIGHT
    cand.x[tid] = x
    cand.y[tid] = y
    cand.yaw[tid] = yaw
    cand.v[tid] = v
    cand.a[tid] = a_end
    cand.delta[tid] = d1
    cand.parent[tid] = parent
    cand.action[tid] = wp.vec2(a1, d1)
    cand.feat[tid] = feat
    cand.dist[tid] = dist
    val = float(0.0)
    for i in range(K):
        val -= inp.weights[b * K + i] * feat[i]
    cand.value[tid] = val
    cand.label[tid] = label
    if insert == 1 and label == 0:
        insert_cell(cand, tid, loc, b, p, layer, table_keys, table_best)
