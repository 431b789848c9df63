"""The IRL likelihood's sums over a cycle's policies (method.md section 6), on the device: for every cycle of a
training's cycle set and every one of LANES lanes, the lane's policies j = lane, lane + LANES, ... (neighbouring
lanes read neighbouring policies) give their largest logit -theta . f and, relative to it, the sums of
exp(logit - max) over 1, the distance, the features and the squared features, and the distance of its
policy of the largest logit (the first of the lane's on ties); the lanes of a cycle are combined
in a fixed order (cycle_means on the device, irl/device.py on the host), so the result does not depend on thread
timing: no atomics. Then training's Adam step on the device (ascent_step). Several weight vectors (the prior's
strengths of a search, trained side by side) share a launch: row s B + b of the per-lane and per-cycle arrays
holds weight vector s on the launch's cycle b, with the same arithmetic as one alone. Twin: irl/maxent.py
cycle_stats, gradient and fisher_diagonal, irl/train.py HostCycles.epoch.

The features are stored cycle after cycle, each cycle feature-major in rows of LANES policies: policy
j = i LANES + lane of cycle c (n_c policies, q_c = ceil(n_c / LANES) rows a feature, its first row r_c) has its
feature k at row r_c + k q_c + i, column lane (zero beyond n_c); its distance at row d_c + i of the distances.
Every lane of a cycle reads one column: a warp's loads are whole rows."""

import warp as wp

from .layout import K, vecK

LANES = wp.constant(64)
"""threads per cycle"""
NO_LOGIT = wp.constant(-3.0e38)
"""the largest logit of a lane without policies"""


@wp.kernel(enable_backward=False)
def lane_sums(
    feats: wp.array2d(dtype=wp.float32),  # (rows, LANES) the feature store
    dist: wp.array2d(dtype=wp.float32),  # (rows, LANES) the distances, in rows of LANES policies
    rows: wp.array(dtype=wp.int32),  # (C,) r_c, each cycle's first feature row
    drows: wp.array(dtype=wp.int32),  # (C,) d_c, each cycle's first distance row
    counts: wp.array(dtype=wp.int32),  # (C,) policies of each cycle
    theta: wp.array2d(dtype=wp.float32),  # (S, K) weight vectors
    c0: int,  # the first cycle of the launch
    nb: int,  # its cycles B (launch dim: (S B, LANES))
    top: wp.array2d(dtype=wp.float32),  # (S B, LANES) the lane's largest logit
    sums: wp.array2d(dtype=wp.vec3),  # (S B, LANES) sums of z, z d (z = exp(logit - top)), d of the lane's top
    ef: wp.array2d(dtype=vecK),  # (S B, LANES) sums of z f
    ef2: wp.array2d(dtype=vecK),  # (S B, LANES) sums of z f^2
):
    b, lane = wp.tid()
    w = b / nb  # the weight vector
    c = c0 + b - w * nb
    n = counts[c]
    q = (n + LANES - 1) // LANES
    r0 = rows[c]
    m = float(NO_LOGIT)
    i = int(0)
    while i * LANES + lane < n:
        logit = float(0.0)
        for k in range(K):
            logit -= theta[w, k] * feats[r0 + k * q + i, lane]
        m = wp.max(m, logit)
        i += 1
    s = float(0.0)
    sd = float(0.0)
    acc = vecK()
    acc2 = vecK()
    d0 = drows[c]
    m_top = float(NO_LOGIT)  # the largest logit again, where the distances are read anyway
    d_top = float(0.0)
    i = int(0)
    while i * LANES + lane < n:
        f = vecK()
        logit = float(0.0)
        for k in range(K):
            f[k] = feats[r0 + k * q + i, lane]
            logit -= theta[w, k] * f[k]
        z = wp.exp(logit - m)
        d = dist[d0 + i, lane]
        if logit > m_top:
            m_top = logit
            d_top = d
        s += z
        sd += z * d
        acc += z * f
        acc2 += z * wp.cw_mul(f, f)
        i += 1
    top[b, lane] = m
    sums[b, lane] = wp.vec3(s, sd, d_top)
    ef[b, lane] = acc
    ef2[b, lane] = acc2


@wp.kernel(enable_backward=False)
def cycle_means(
    top: wp.array2d(dtype=wp.float32),  # (S B, LANES) of lane_sums
    sums: wp.array2d(dtype=wp.vec3),
    ef: wp.array2d(dtype=vecK),
    mean: wp.array2d(dtype=wp.float64),  # (S B, K) E_p[f] of each cycle
):
    """Each cycle's expected features from its lanes, combined in lane order in float64, one thread per
    (weight vector and cycle, feature). Twin: irl/device.py DeviceCycles._mean."""
    b, k = wp.tid()
    mx = top[b, 0]
    for lane in range(1, LANES):
        mx = wp.max(mx, top[b, lane])
    z = wp.float64(0.0)
    e = wp.float64(0.0)
    for lane in range(LANES):
        w = wp.exp(wp.float64(top[b, lane]) - wp.float64(mx))
        z += w * wp.float64(sums[b, lane][0])
        e += w * wp.float64(ef[b, lane][k])
    mean[b, k] = e / z


@wp.kernel(enable_backward=False)
def ascent_step(
    mean: wp.array2d(dtype=wp.float64),  # (S B, K) of cycle_means over cycles c0 .. c0 + B - 1
    demos: wp.array(dtype=wp.float64),  # (C,) demonstrations of each cycle
    f_demo: wp.array2d(dtype=wp.float64),  # (C, K) the sum of each cycle's demonstrations' features
    mask: wp.array(dtype=wp.float64),  # (K,) 1 for a learned weight
    c0: int,
    n_batch: int,
    l2: wp.array(dtype=wp.float64),  # (S,) each weight vector's prior strength
    lr: wp.float64,
    b1: wp.float64,
    b2: wp.float64,
    eps: wp.float64,
    bias1: wp.float64,  # 1 - b1^t
    bias2: wp.float64,  # 1 - b2^t
    nonnegative: int,
    theta: wp.array2d(dtype=wp.float64),  # (S, K) normalized weights, updated
    theta32: wp.array2d(dtype=wp.float32),  # (S, K) theta rounded, as lane_sums reads it
    adam_m: wp.array2d(dtype=wp.float64),  # (S, K) Adam's moments, updated
    adam_v: wp.array2d(dtype=wp.float64),
    gsum: wp.array2d(dtype=wp.float64),  # (S, K) sum over the epoch's mini-batches of gradient x cycles
):
    """One mini-batch of training's gradient ascent, one thread per (weight vector, weight): the mean
    per-demonstration gradient of the log-likelihood, less the L2 prior, masked, and an Adam step with the
    optional projection onto theta >= 0. Twin: irl/train.py HostCycles.epoch (maxent.gradient and maxent.Adam)."""
    w, k = wp.tid()
    num = wp.float64(0.0)
    m_sum = wp.float64(0.0)
    fd = wp.float64(0.0)
    for b in range(n_batch):
        c = c0 + b
        num += demos[c] * mean[w * n_batch + b, k]
        m_sum += demos[c]
        fd += f_demo[c, k]
    g = (num - fd) / wp.max(m_sum, wp.float64(1.0))
    g = (g - l2[w] * theta[w, k]) * mask[k]
    gsum[w, k] = gsum[w, k] + g * wp.float64(n_batch)
    am = b1 * adam_m[w, k] + (wp.float64(1.0) - b1) * g
    av = b2 * adam_v[w, k] + (wp.float64(1.0) - b2) * g * g
    adam_m[w, k] = am
    adam_v[w, k] = av
    out = theta[w, k] + lr * (am / bias1) / (wp.sqrt(av / bias2) + eps)
    if nonnegative != 0:
        out = wp.max(out, wp.float64(0.0))
    theta[w, k] = out
    theta32[w, k] = wp.float32(out)
