"""A readable NumPy reference of one planning cycle (house style, practice 6).

Same algorithm as kernels/planner.py, vectorized over (parent, action) in float32: sampling, integration,
features, labels, projection distance, pruning (labels, best per cell, N best) and backtracking. Tests check the
Warp planner against it on small configurations."""

from __future__ import annotations

import numpy as np

from drive_irl.config import Config
from drive_irl.layout import K
from drive_irl.world.maps import FeatureMap, bilinear
from drive_irl.world.odometry import Odometry
from .planner import (
    STATE_KEYS,
    PolicySet,
    braking_fallback,
    odometry_samples,
    plan_params,
    stop_line_table,
)
from drive_irl.world.trig import sin_cos
from drive_irl.world.vehicle import bicycle_step_f32, profile_speed, smoothstep, smoothstep_rate

f32 = np.float32
U32 = np.uint32
INVALID_KEY = 2147483647
LABEL_OFF_ROAD, LABEL_DYNAMICS, LABEL_COLLISION, LABEL_RED_LIGHT = 1, 2, 4, 8


def pcg_hash(x: np.ndarray) -> np.ndarray:
    """Twin of drive_irl.kernels.planner.pcg_hash on uint32 arrays (wrapping arithmetic)."""
    x = np.asarray(x, dtype=U32)
    with np.errstate(over="ignore"):
        state = x * U32(747796405) + U32(2891336453)
        word = ((state >> ((state >> U32(28)) + U32(4))) ^ state) * U32(277803737)
    return (word >> U32(22)) ^ word


def unit_float(h: np.ndarray) -> np.ndarray:
    return (h >> U32(8)).astype(f32) * f32(5.9604645e-08)


def wrap(a):
    two_pi = f32(6.2831853)
    return a - two_pi * np.floor((a + f32(3.14159265)) / two_pi)


def ordered_range(lo, hi):
    m = f32(0.5) * (lo + hi)
    bad = lo > hi
    return np.where(bad, m, lo), np.where(bad, m, hi)


def stratum_value(lo, hi, anchor, i, n: int, u, power: int):
    """NumPy twin of drive_irl.kernels.planner.stratum_value (the same float32 operations); i: integer stratum indices."""
    if power <= 1:
        return lo + (i.astype(f32) + u) / f32(n) * (hi - lo)
    lo, hi, anchor, u = np.broadcast_arrays(*(np.asarray(x, dtype=f32) for x in (lo, hi, anchor, u)))
    w = (hi - lo) / f32(n)
    a = lo + i.astype(f32) * w
    b = a + w
    plain = a + u * w
    left = anchor - a
    with np.errstate(divide="ignore", invalid="ignore"):
        pl = left / w
        on_left = u < pl
        t = np.where(on_left, (pl - u) / pl, (u - pl) / (f32(1.0) - pl)).astype(f32)
    tp = t
    for _ in range(power - 1):
        tp = tp * t
    warped = anchor + tp * np.where(on_left, -left, b - anchor)
    return np.where((w <= 0) | (anchor < a) | (anchor > b), plain, warped).astype(f32)


def sample_actions(v0, a0, d0, parent, layer, cycle, p) -> tuple[np.ndarray, np.ndarray]:
    """(P,) parent states -> (P, A) end accelerations and wheel angles (method.md section 2)."""
    A = p.n_actions
    action = np.arange(A, dtype=np.int64)[None, :]
    pid = (parent[:, None].astype(np.int64) * A + action).astype(U32)
    h = pcg_hash(U32(p.seed) ^ pcg_hash(U32(cycle) ^ pcg_hash(U32(layer) ^ pcg_hash(pid))))
    u_lon = unit_float(pcg_hash(h))
    u_lat = unit_float(pcg_hash(h ^ U32(2654435769)))
    i_lon = action // p.n_lat
    i_lat = action % p.n_lat
    v0, a0, d0 = v0[:, None], a0[:, None], d0[:, None]
    L = f32(p.wheelbase)
    alat0 = v0 * v0 * np.tan(d0) / L
    fr = np.sqrt(np.maximum(f32(p.a_fric) * f32(p.a_fric) - alat0 * alat0, f32(0.0)))
    lo, hi = ordered_range(np.maximum(np.maximum(f32(p.a_min), a0 - f32(p.dj)), -fr),
                           np.minimum(np.minimum(f32(p.a_max), a0 + f32(p.dj)), fr))
    a1 = stratum_value(lo, hi, f32(0.0), i_lon, p.n_lon, u_lon, p.warp_lon)
    bound = np.minimum(f32(p.delta_max), np.arctan(L * f32(p.a_lat_max) / np.maximum(v0 * v0, f32(1e-3))))
    lo, hi = ordered_range(np.maximum(-bound, d0 - f32(p.dd)), np.minimum(bound, d0 + f32(p.dd)))
    d1 = stratum_value(lo, hi, d0, i_lat, p.n_lat, u_lat, p.warp_lat)
    return a1.astype(f32), d1.astype(f32)


def _target_speed(v_map, x, y, t_abs, stops, p):
    vt = v_map
    for s in stops:
        if s[5] <= t_abs <= s[6]:
            rx, ry = x - s[0], y - s[1]
            along = rx * s[2] + ry * s[3]
            lat = np.abs(-rx * s[3] + ry * s[2])
            hit = (along < 0) & (along > -100.0) & (lat < s[4])
            d = np.maximum(-along - f32(p.stop_margin), f32(0.0))
            vt = np.where(hit, np.minimum(vt, np.sqrt(f32(2.0 * p.stop_decel) * d)), vt)
    return vt


def _crosses_red(x0, y0, x1, y1, t_abs, stops):
    out = np.zeros(x1.shape, dtype=bool)
    for s in stops:
        if s[5] <= t_abs <= s[6]:
            a0 = (x0 - s[0]) * s[2] + (y0 - s[1]) * s[3]
            a1 = (x1 - s[0]) * s[2] + (y1 - s[1]) * s[3]
            lat = np.abs(-(x1 - s[0]) * s[3] + (y1 - s[1]) * s[2])
            out |= (a0 < 0) & (a1 >= 0) & (lat < s[4])
    return out


def _stop_bound(v, a, b, j):
    """Twin of drive_irl.kernels.planner.stop_bound (float32): shortest stopping distance and its time."""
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


def _cannot_stop_at_red(x, y, yaw, v, a, t_abs, stops, p):
    """Twin of drive_irl.kernels.planner.cannot_stop_at_red."""
    sd, st = _stop_bound(v, a, -f32(p.a_min), p.j_max)
    sin_y, cos_y = sin_cos(yaw)
    out = np.zeros(x.shape, dtype=bool)
    for s in stops:
        rx, ry = x - s[0], y - s[1]
        along = rx * s[2] + ry * s[3]
        lat = np.abs(-rx * s[3] + ry * s[2])
        ahead = cos_y * s[2] + sin_y * s[3]
        out |= ((t_abs >= s[5]) & (t_abs + st <= s[6]) & (along < 0) & (lat < s[4]) & (ahead > 0)
                & (sd * ahead > -along))
    return out


def expand_reference(parents: dict[str, np.ndarray], layer: int, is_last: bool, fmap: FeatureMap,
                     stops: np.ndarray, odo: np.ndarray | None, weights: np.ndarray, t0: float, cycle: int,
                     p) -> dict[str, np.ndarray]:
    """Expand P parents (arrays (P,) per state key, 'feat' (P, K), 'dist' (P,)) into (P * A,) candidates."""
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
    T, dt, L = f32(p.big_t), f32(p.dt), f32(p.wheelbase)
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
        x, y, yaw = bicycle_step_f32(x, y, yaw, v_m, d_m, L, dt)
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
        vt = _target_speed(m[..., 6], x, y, t_abs, stops, p)
        sin_d, cos_d = sin_cos(d)
        rc = f32(1.0) / cos_d
        kappa = sin_d * rc * inv_l
        alat = v * v * kappa
        jlat = f32(2.0) * v * a * kappa + v * v * d_rate * (rc * rc * inv_l)
        nrm = np.maximum(np.sqrt(m[..., 3] ** 2 + m[..., 4] ** 2), f32(1e-6))
        sin_y, cos_y = sin_cos(yaw)
        cosd = (cos_y * m[..., 3] + sin_y * m[..., 4]) / nrm
        creep = np.where((v > f32(1e-3)) & (v < f32(p.v_creep)), f32(1.0) - v * f32(p.inv_v_creep), f32(0.0))
        sq = lambda z: z * z  # noqa: E731
        inc = np.stack([sq((v - vt) * f32(p.inv_v_scale)), sq(a * f32(p.inv_a_scale)), sq(j * f32(p.inv_j_scale)),
                        sq(alat * f32(p.inv_alat_scale)), sq(jlat * f32(p.inv_jlat_scale)), np.zeros_like(v), creep,
                        m[..., 0], m[..., 1], m[..., 2], f32(1.0) - cosd, m[..., 5] * v * f32(p.inv_v_scale)],
                       axis=-1)
        feat = feat + w * inc
        label |= np.where(m[..., 7] < 0.5, LABEL_OFF_ROAD, 0)
        label |= np.where(m[..., 7] < -0.25, LABEL_COLLISION, 0)
        label |= np.where((np.abs(alat) > f32(p.a_lat_max * 1.05)) | (v > f32(p.v_max)), LABEL_DYNAMICS, 0)
        label |= np.where(_crosses_red(xp, yp, x, y, t_abs, stops), LABEL_RED_LIGHT, 0)
        if odo is not None:
            o = odo[layer * p.n_sub + k]
            ex, ey = x - o[0], y - o[1]
            dy = wrap(yaw - o[2])
            dist = dist + pdisc * (np.sqrt(ex * ex + ey * ey) + f32(p.w_yaw) * dy * dy) * dt
    if is_last:
        feat[..., 5] += disc * (f32(1.0) - cosd)
    a_end = np.where(stopped, f32(0.0), a1)
    d1 = np.where(moved, d1, d0)  # no steering at standstill (drive_irl.kernels.planner.expand)
    label |= np.where(_cannot_stop_at_red(x, y, yaw, v, a_end, f32(f32(t0) + t_layer) + T, stops, p),
                      LABEL_RED_LIGHT, 0)
    value = -(feat * weights.astype(f32)).sum(axis=-1)
    flat = lambda z: z.reshape(P * A, *z.shape[2:])  # noqa: E731
    return {"x": flat(x), "y": flat(y), "yaw": flat(yaw), "v": flat(v), "a": flat(a_end),
            "delta": flat(d1), "parent": flat(np.repeat(np.arange(P)[:, None], A, axis=1)),
            "a1": flat(a1), "d1": flat(d1), "feat": flat(feat), "dist": flat(dist), "value": flat(value),
            "label": flat(label)}


def cell_keys(c: dict[str, np.ndarray], p) -> np.ndarray:
    """Twin of drive_irl.kernels.planner.cell_key: int64 keys in [0, INVALID_KEY)."""
    off = 1073741824
    q = lambda z, inv: (np.floor(z * f32(inv)).astype(np.int64) + off).astype(U32)  # noqa: E731
    h = pcg_hash(q(c["x"], p.inv_cx) ^ pcg_hash(q(c["y"], p.inv_cy) ^ pcg_hash(
        q(wrap(c["yaw"]), p.inv_cyaw) ^ pcg_hash(q(c["v"], p.inv_cv)))))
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
    """Twin of the diversity-cell key of drive_irl.kernels.planner.coarse_keys."""
    off = 1073741824
    q = lambda z, inv: (np.floor(z * f32(inv)).astype(np.int64) + off).astype(U32)  # noqa: E731
    h = pcg_hash(q(c["x"], p.inv_div_xy) ^ pcg_hash(q(c["y"], p.inv_div_xy) ^ pcg_hash(
        q(c["v"], p.inv_div_v) ^ U32(2654435769))))
    k = (h >> U32(1)).astype(np.int64)
    return np.where(k == INVALID_KEY, INVALID_KEY - 1, k)


def plan_reference(cfg: Config, fmap: FeatureMap, stop_lines, start: dict, weights: np.ndarray, t0: float = 0.0,
                   cycle: int = 0, odometry: Odometry | None = None) -> PolicySet:
    """One cycle of the planner in NumPy; returns the same PolicySet layout as Planner.plan."""
    p = plan_params(cfg, fmap)
    H, N = cfg.planner.horizon_steps, cfg.planner.budget
    stops = stop_line_table(stop_lines)
    odo = None if odometry is None else odometry_samples(odometry, t0, cfg)
    w = np.asarray(weights, dtype=f32)
    nodes = {k: np.zeros((H + 1, N), dtype=f32) for k in (*STATE_KEYS, "a1", "d1")}
    parent_slots = np.zeros((H + 1, N), dtype=np.int64)
    counts = np.zeros(H + 1, dtype=np.int64)
    for k in STATE_KEYS:
        nodes[k][0, 0] = max(float(start[k]), 0.0) if k == "v" else float(start[k])
    counts[0] = 1
    layer = {k: nodes[k][0, :1].copy() for k in STATE_KEYS}
    layer["feat"] = np.zeros((1, K), dtype=f32)
    layer["dist"] = np.zeros(1, dtype=f32)
    n_valid, n_cand = [], []
    feats = value = dist = None
    for t in range(H):
        c = expand_reference(layer, t, t == H - 1, fmap, stops, odo, w, t0, cycle, p)
        n_cand.append(len(c["value"]))
        n_valid.append(int((c["label"] == 0).sum()))
        keep = prune_reference(c, N, p)
        n = len(keep)
        counts[t + 1] = n
        for k in (*STATE_KEYS, "a1", "d1"):
            nodes[k][t + 1, :n] = c[k][keep]
        parent_slots[t + 1, :n] = c["parent"][keep]
        layer = {k: c[k][keep] for k in (*STATE_KEYS, "feat", "dist")}
        feats, value, dist = c["feat"][keep], c["value"][keep], c["dist"][keep]
    n = int(counts[H])
    paths = np.zeros((n, H + 1), dtype=np.int32)
    for r in range(n):
        s = r
        for t in range(H, 0, -1):
            paths[r, t] = s
            s = parent_slots[t, s]
        paths[r, 0] = s
    ps = PolicySet(feats if n else np.zeros((0, K), f32), value if n else np.zeros(0, f32),
                   dist if n else np.zeros(0, f32), -1, n == 0, paths, nodes, counts, np.array(n_valid),
                   np.array(n_cand))
    if n == 0:
        ps.fallback_states = braking_fallback(start, cfg)
    else:
        ps.selected = int(np.argmax(value))
    return ps
