"""The IRL likelihood's sums over a cycle's policies (method.md section 6), on the device: for every cycle of a
padded cycle set (irl/maxent.py Batch.padded) and every one of LANES lanes, the lane's policies j = lane,
lane + LANES, ... (neighbouring lanes read neighbouring policies) give their largest logit -theta . f and,
relative to it, the sums of exp(logit - max) over 1, the distance, the features and the squared features.
The host combines the lanes of a cycle in a fixed order (irl/device.py), so the result does not depend on
thread timing: no atomics. Twin: irl/maxent.py cycle_stats and fisher_diagonal."""

import warp as wp

from .layout import K, vecK

LANES = wp.constant(64)
"""threads per cycle"""
NO_LOGIT = wp.constant(-3.0e38)
"""the largest logit of a lane without policies"""


@wp.kernel(enable_backward=False)
def lane_sums(
    feats: wp.array3d(dtype=wp.float32),  # (C, K, n) padded features, feature-major
    dist: wp.array2d(dtype=wp.float32),  # (C, n) padded distances
    counts: wp.array(dtype=wp.int32),  # (C,) policies of each cycle
    theta: wp.array(dtype=wp.float32),  # (K,)
    c0: int,  # the first cycle of the launch
    top: wp.array2d(dtype=wp.float32),  # (B, LANES) the lane's largest logit
    sums: wp.array2d(dtype=wp.vec3),  # (B, LANES) sums of z, z d, 0 (z = exp(logit - top))
    ef: wp.array2d(dtype=vecK),  # (B, LANES) sums of z f
    ef2: wp.array2d(dtype=vecK),  # (B, LANES) sums of z f^2
):
    b, lane = wp.tid()
    c = c0 + b
    n = counts[c]
    m = float(NO_LOGIT)
    j = lane
    while j < n:
        logit = float(0.0)
        for k in range(K):
            logit -= theta[k] * feats[c, k, j]
        m = wp.max(m, logit)
        j += LANES
    s = float(0.0)
    sd = float(0.0)
    acc = vecK()
    acc2 = vecK()
    j = lane
    while j < n:
        f = vecK()
        logit = float(0.0)
        for k in range(K):
            f[k] = feats[c, k, j]
            logit -= theta[k] * f[k]
        z = wp.exp(logit - m)
        s += z
        sd += z * dist[c, j]
        acc += z * f
        acc2 += z * wp.cw_mul(f, f)
        j += LANES
    top[b, lane] = m
    sums[b, lane] = wp.vec3(s, sd, 0.0)
    ef[b, lane] = acc
    ef2[b, lane] = acc2
