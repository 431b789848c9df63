"""Twin of kernels/expansion.py: one expansion step over (parent, action), vectorized, float32."""

from __future__ import annotations

import numpy as np

from drive_irl import layout as L
from drive_irl.world.maps import FeatureMap, bilinear
from drive_irl.world.traffic import boxes_overlap
from drive_irl.world.trig import sin_cos, wrap
from drive_irl.world.vehicle import bicycle_step_f32, profile_speed, smoothstep, smoothstep_rate

from .sampling import sample_actions

f32 = np.float32


BIG = f32(3.0e38)  # kernels.layout.BIG


def stop_speed(x, y, t_abs, stops, p):
    """Twin of kernels.expansion.stop_speed."""
    vt = np.full(np.shape(x), BIG, dtype=f32)
    for s in stops:
        if s[L.S_RED_START] <= t_abs <= s[L.S_RED_END]:
            rx, ry = x - s[L.S_X], y - s[L.S_Y]
            along = rx * s[L.S_COS] + ry * s[L.S_SIN]
            lat = np.abs(-rx * s[L.S_SIN] + ry * s[L.S_COS])
            hit = (along < 0) & (along > -100.0) & (lat < s[L.S_HALF])
            d = np.maximum(-along - f32(p.stop_margin), f32(0.0))
            vt = np.where(hit, np.minimum(vt, np.sqrt(f32(2.0 * p.stop_decel) * d)), vt)
    return vt


def crosses_red(x0, y0, x1, y1, t_abs, stops):
    """Twin of kernels.expansion.crosses_red."""
    out = np.zeros(x1.shape, dtype=bool)
    for s in stops:
        if s[L.S_RED_START] <= t_abs <= s[L.S_RED_END]:
            a0 = (x0 - s[L.S_X]) * s[L.S_COS] + (y0 - s[L.S_Y]) * s[L.S_SIN]
            a1 = (x1 - s[L.S_X]) * s[L.S_COS] + (y1 - s[L.S_Y]) * s[L.S_SIN]
            lat = np.abs(-(x1 - s[L.S_X]) * s[L.S_SIN] + (y1 - s[L.S_Y]) * s[L.S_COS])
            out |= (a0 < 0) & (a1 >= 0) & (lat < s[L.S_HALF])
    return out


def stop_bound(v, a, b, j):
    """Twin of kernels.expansion.stop_bound (float32): shortest stopping distance and its time."""
    b, j = f32(b), f32(j)
    tr = np.maximum((a + b) / j, f32(0.0))
    t1 = (a + np.sqrt(a * a + f32(2.0) * j * np.maximum(v, f32(0.0)))) / j
    s1 = v * t1 + f32(0.5) * a * t1 * t1 - j * t1 * t1 * t1 / f32(6.0)
    vr = v + a * tr - f32(0.5) * j * tr * tr
    sr = v * tr + f32(0.5) * a * tr * tr - j * tr * tr * tr / f32(6.0)
    first = t1 <= tr
    dist = np.where(first, s1, sr + vr * vr / (f32(2.0) * b))
    time = np.where(first, t1, tr + vr / b)
    still = v <= 0
    return np.where(still, f32(0.0), dist), np.where(still, f32(0.0), time)


def cannot_stop_at_red(x, y, yaw, v, a, t_abs, stops, p):
    """Twin of kernels.expansion.cannot_stop_at_red."""
    sd, st = stop_bound(v, a, -f32(p.a_min), p.j_max)
    sin_y, cos_y = sin_cos(yaw)
    out = np.zeros(x.shape, dtype=bool)
    for s in stops:
        rx, ry = x - s[L.S_X], y - s[L.S_Y]
        along = rx * s[L.S_COS] + ry * s[L.S_SIN]
        lat = np.abs(-rx * s[L.S_SIN] + ry * s[L.S_COS])
        ahead = cos_y * s[L.S_COS] + sin_y * s[L.S_SIN]
        out |= (
            (t_abs >= s[L.S_RED_START])
            & (t_abs + st <= s[L.S_RED_END])
            & (along < 0)
            & (lat < s[L.S_HALF])
            & (ahead > 0)
            & (sd * ahead > -along)
        )
    return out


def traffic_terms(x, y, cy, sy, v, step, traffic, p):
    """Twin of kernels.expansion.traffic_terms over arrays of ego sub-step states: the integrands of
    headway_ahead, closing_ahead, headway_behind and the overlap flag (bool)."""
    sizes, poses, speeds = traffic
    shape = np.shape(x)
    gap_a = np.full(shape, BIG, f32)
    v_a = np.zeros(shape, f32)
    gap_b = np.full(shape, BIG, f32)
    v_b = np.zeros(shape, f32)
    hit = np.zeros(shape, bool)
    ehl, ehw, mg = f32(p.ego_half_length), f32(p.ego_half_width), f32(p.veh_margin)
    for i in range(len(sizes)):
        vi = f32(speeds[step, i])
        if vi < 0:
            continue
        qx, qy, qc, qs = (f32(c) for c in poses[step, i])
        hl, hw, other = f32(sizes[i, L.V_HALF_LENGTH]), f32(sizes[i, L.V_HALF_WIDTH]), sizes[i, L.V_OTHER_LANE]
        rx, ry = qx - x, qy - y
        along = rx * cy + ry * sy
        lat = -rx * sy + ry * cy
        reach = ehl + ehw + hl + hw + f32(2.0) * mg
        follower = (along <= -ehl) & (other < 0.5) & bool(p.ignore_followers)
        near = ~follower & (np.abs(along) < reach) & (np.abs(lat) < reach)
        hit |= near & boxes_overlap(x, y, cy, sy, ehl + mg, ehw + mg, qx, qy, qc, qs, hl + mg, hw + mg)
        corridor = np.abs(lat) < ehw + hw + f32(p.corridor)
        v_along = vi * (qc * cy + qs * sy)
        gap = along - ehl - hl
        ahead = corridor & (along > 0) & (gap < gap_a)
        gap_a, v_a = np.where(ahead, gap, gap_a), np.where(ahead, v_along, v_a)
        if other > 0.5:
            gap = -along - ehl - hl
            behind = corridor & ~(along > 0) & (gap < gap_b)
            gap_b, v_b = np.where(behind, gap, gap_b), np.where(behind, v_along, v_b)
    inv_h = f32(p.inv_headway)
    has_a = gap_a < BIG
    g = np.where(has_a, np.maximum(gap_a, f32(0.0)), f32(0.0))
    headway = np.where(has_a, np.exp(-g / np.maximum(v, f32(0.1)) * inv_h), f32(0.0))
    closing = v - v_a
    close = np.where(
        has_a & (closing > 0), np.minimum(f32(p.ttc) * closing / np.maximum(g, f32(0.1)), f32(1.0)), f32(0.0)
    )
    gb = np.where(gap_b < BIG, np.maximum(gap_b, f32(0.0)), f32(0.0))
    behind = np.where(gap_b < BIG, np.exp(-gb / np.maximum(v_b, f32(0.1)) * inv_h), f32(0.0))
    return headway.astype(f32), close.astype(f32), behind.astype(f32), hit


def expand_reference(
    parents: dict[str, np.ndarray],
    layer: int,
    is_last: bool,
    fmap: FeatureMap,
    stops: np.ndarray,
    odo: np.ndarray | None,
    weights: np.ndarray,
    t0: float,
    cycle: int,
    p,
    traffic=None,
) -> dict[str, np.ndarray]:
    """Expand P parents (arrays (P,) per state key, 'feat' (P, K), 'dist' (P,)) into (P * A,) candidates;
    ``traffic``: (sizes, poses, speeds) of the other vehicles in the local frame, as uploaded (or None)."""
    P = len(parents["x"])
    A = p.n_actions
    v0, a0, d0 = (parents[k].astype(f32) for k in ("v", "a", "delta"))
    a1, d1 = sample_actions(v0, a0, d0, np.arange(P), layer, cycle, p)
    rep = lambda a: np.repeat(a.astype(f32)[:, None], A, axis=1)  # noqa: E731
    x, y, yaw = rep(parents["x"]), rep(parents["y"]), rep(parents["yaw"])
    v0, a0, d0 = rep(v0), rep(a0), rep(d0)
    feat = np.repeat(parents["feat"].astype(f32)[:, None, :], A, axis=1)
    dist = rep(parents["dist"])
    label = np.zeros((P, A), dtype=np.int32)
    stopped = np.zeros((P, A), dtype=bool)
    moved = np.zeros((P, A), dtype=bool)
    T, dt, wb = f32(p.big_t), f32(p.dt), f32(p.wheelbase)
    inv_t, inv_l = f32(p.inv_big_t), f32(p.inv_wheelbase)
    t_layer = f32(layer) * T
    disc = np.exp(f32(p.log_gamma) * t_layer, dtype=f32)
    disc_step = np.exp(f32(p.log_gamma) * dt, dtype=f32)
    pdisc = np.exp(f32(p.log_alpha) * t_layer, dtype=f32)
    pdisc_step = np.exp(f32(p.log_alpha) * dt, dtype=f32)
    cosd = np.ones((P, A), dtype=f32)
    v = v0
    a = a0
    for k in range(p.n_sub):
        tau_m = (f32(k) + f32(0.5)) * dt
        u_m = tau_m * inv_t
        v_m = np.where(stopped, f32(0.0), np.maximum(profile_speed(v0, a0, a1, T, tau_m, u_m), f32(0.0)))
        moved |= v_m > 0
        d_m = d0 + (d1 - d0) * smoothstep(u_m)
        xp, yp = x, y
        x, y, yaw = bicycle_step_f32(x, y, yaw, v_m, d_m, wb, dt)
        tau = f32(k + 1) * dt
        u = tau * inv_t
        v = profile_speed(v0, a0, a1, T, tau, u)
        j = (a1 - a0) * smoothstep_rate(u) * inv_t
        stopped = stopped | (v <= 0)
        v = np.where(stopped, f32(0.0), v)
        a = np.where(stopped, f32(0.0), a0 + (a1 - a0) * smoothstep(u))
        j = np.where(stopped, f32(0.0), j)
        d = d0 + (d1 - d0) * smoothstep(u)
        d_rate = (d1 - d0) * smoothstep_rate(u) * inv_t
        t_rel = t_layer + tau
        t_abs = f32(t0) + t_rel
        disc = f32(disc * disc_step)
        pdisc = f32(pdisc * pdisc_step)
        w = f32(disc * dt)
        m = bilinear(fmap, x, y)
        v_stop = stop_speed(x, y, t_abs, stops, p)
        vt = np.minimum(m[..., L.CH_TARGET_SPEED], v_stop)
        r = v / np.maximum(np.minimum(m[..., L.CH_SPEED_LIMIT], v_stop), f32(p.v_creep))
        s_off, c_off = m[..., L.CH_LANE_OFFSET], m[..., L.CH_CURVE]
        sin_d, cos_d = sin_cos(d)
        rc = f32(1.0) / cos_d
        kappa = sin_d * rc * inv_l
        alat = v * v * kappa
        jlat = f32(2.0) * v * a * kappa + v * v * d_rate * (rc * rc * inv_l)
        nrm = np.maximum(np.sqrt(m[..., L.CH_COS] ** 2 + m[..., L.CH_SIN] ** 2), f32(1e-6))
        sin_y, cos_y = sin_cos(yaw)
        cosd = (cos_y * m[..., L.CH_COS] + sin_y * m[..., L.CH_SIN]) / nrm
        creep = np.where((v > f32(1e-3)) & (v < f32(p.v_creep)), f32(1.0) - v * f32(p.inv_v_creep), f32(0.0))
        sq = lambda z: z * z  # noqa: E731
        inc = np.zeros((*v.shape, L.K), dtype=f32)  # by feature (drive_irl.layout.FEATURES); end terms stay 0
        inc[..., L.F_VELOCITY_DEVIATION] = sq((v - vt) * f32(p.inv_v_scale))
        inc[..., L.F_ACCELERATION_LON] = sq(a * f32(p.inv_a_scale))
        inc[..., L.F_JERK_LON] = sq(j * f32(p.inv_j_scale))
        inc[..., L.F_ACCELERATION_LAT] = sq(alat * f32(p.inv_alat_scale))
        inc[..., L.F_JERK_LAT] = sq(jlat * f32(p.inv_jlat_scale))
        inc[..., L.F_CREEPING] = creep
        inc[..., L.F_LANE_CENTER] = m[..., L.CH_LANE_CENTER]
        inc[..., L.F_CURB] = m[..., L.CH_CURB]
        inc[..., L.F_LANE_COST] = m[..., L.CH_LANE_COST]
        inc[..., L.F_DIRECTION] = f32(1.0) - cosd
        inc[..., L.F_CONFLICT] = m[..., L.CH_CONFLICT] * v * f32(p.inv_v_scale)
        inc[..., L.F_SPEED_RATIO] = r * r
        inc[..., L.F_SPEED_SHORTFALL] = np.maximum(f32(p.r_max) - r, f32(0.0)) * f32(p.inv_r_max)
        inc[..., L.F_OFFSET_SQ] = m[..., L.CH_LANE_CENTER] * m[..., L.CH_LANE_CENTER]
        inc[..., L.F_OFFSET_LEFT] = f32(0.5) * (f32(1.0) + s_off)
        inc[..., L.F_OFFSET_RIGHT] = f32(0.5) * (f32(1.0) - s_off)
        inc[..., L.F_CURVE_INSIDE] = f32(0.5) * (np.abs(c_off) + s_off * c_off)
        inc[..., L.F_CURVE_OUTSIDE] = f32(0.5) * (np.abs(c_off) - s_off * c_off)
        if traffic is not None and len(traffic[0]):
            hw, cl, hb, hit = traffic_terms(x, y, cos_y, sin_y, v, layer * p.n_sub + k, traffic, p)
            inc[..., L.F_HEADWAY_AHEAD], inc[..., L.F_CLOSING_AHEAD], inc[..., L.F_HEADWAY_BEHIND] = hw, cl, hb
            label |= np.where(hit, L.LABEL_VEHICLE, 0)
        feat = feat + w * inc
        label |= np.where(m[..., L.CH_DRIVABLE] < 0.5, L.LABEL_OFF_ROAD, 0)
        label |= np.where(m[..., L.CH_DRIVABLE] < -0.25, L.LABEL_COLLISION, 0)
        label |= np.where((np.abs(alat) > f32(p.a_lat_max * 1.05)) | (v > f32(p.v_max)), L.LABEL_DYNAMICS, 0)
        label |= np.where(crosses_red(xp, yp, x, y, t_abs, stops), L.LABEL_RED_LIGHT, 0)
        if odo is not None:
            o = odo[layer * p.n_sub + k]
            ex, ey = x - o[0], y - o[1]
            dy = wrap(yaw - o[2])
            dist = dist + pdisc * (np.sqrt(ex * ex + ey * ey) + f32(p.w_yaw) * dy * dy) * dt
    if is_last:
        feat[..., L.F_END_DIRECTION] += disc * (f32(1.0) - cosd)
    a_end = np.where(stopped, f32(0.0), a1)
    d1 = np.where(moved, d1, d0)  # no steering at standstill (kernels.expansion.expand)
    label |= np.where(
        cannot_stop_at_red(x, y, yaw, v, a_end, f32(f32(t0) + t_layer) + T, stops, p), L.LABEL_RED_LIGHT, 0
    )
    value = -(feat * weights.astype(f32)).sum(axis=-1)
    flat = lambda z: z.reshape(P * A, *z.shape[2:])  # noqa: E731
    return {
        "x": flat(x),
        "y": flat(y),
        "yaw": flat(yaw),
        "v": flat(v),
        "a": flat(a_end),
        "delta": flat(d1),
        "parent": flat(np.repeat(np.arange(P)[:, None], A, axis=1)),
        "a1": flat(a1),
        "d1": flat(d1),
        "feat": flat(feat),
        "dist": flat(dist),
        "value": flat(value),
        "label": flat(label),
    }
