"""Path-integral maximum-entropy IRL numerics (method.md section 6; paper: Eq. likelihood and gradient).

Cycles are segments of one policy array: cycle c owns rows ``starts[c] : starts[c] + counts[c]``.
All functions are vectorized over a batch of cycles with ``np.*.reduceat``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Batch:
    """A set of cycles, contiguous in memory."""

    features: np.ndarray
    """(P, K) float features (normalized or raw, as the caller chooses)"""
    distance: np.ndarray
    """(P,) time-averaged projection distance [m]"""
    starts: np.ndarray
    """(C,) first row of each cycle (relative to ``features``)"""
    demo_rows: np.ndarray
    """(D,) rows of demonstration policies (relative)"""
    demo_cycle: np.ndarray
    """(D,) cycle (0 .. C-1) of each demonstration row"""
    padded: np.ndarray | None = None
    """optional (C, K, n) the same features cycle by cycle, feature-major, zero beyond each cycle's count
    (:func:`padded_blocks`): the matrix products then run over contiguous rows of one shape, whatever the
    cycles' sizes (about 3x faster than over (n, K), and 4 to 8x faster than segments of unequal sizes)"""
    padded_distance: np.ndarray | None = None
    """(C, n) the distances laid out as ``padded`` (with it)"""

    @property
    def n_cycles(self) -> int:
        return len(self.starts)


def segment_softmax(logits: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """p within each segment and log Z per segment, computed with log-sum-exp (stable for any scale)."""
    mx = np.maximum.reduceat(logits, starts)
    seg = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, len(logits))))
    z = np.exp(logits - mx[seg])
    s = np.add.reduceat(z, starts)
    return z / s[seg], mx + np.log(s)


def segment_argmax(values: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """The row of each segment's largest value (ties: the first row), for segments that are not empty."""
    mx = np.maximum.reduceat(values, starts)
    seg = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, len(values))))
    rows = np.where(values == mx[seg], np.arange(len(values)), len(values))
    return np.minimum.reduceat(rows, starts)


def cycle_stats(theta: np.ndarray, b: Batch, metrics: bool = True) -> dict[str, np.ndarray]:
    """Per cycle: E_p[f] (C, K), demo mean features (C, K), log-likelihood, EVD, ED, m_c.

    p_c(pi | theta) = exp(-theta . f_pi) / Z_c;  ln p = -theta . f - ln Z;
    EVD_c = E_p[V] - mean_{pi in D} V(pi) with V = -theta . f (signed, method.md section 7; ``evd_abs`` is its
    magnitude);  ED_c = sum_pi p(pi) d(pi); ``od``: the distance of the cycle's optimal policy (the largest
    value; ties: the first).
    Every cycle of the batch must hold at least one demonstration (demo_cycle sorted). ``metrics=False``: only
    E_p[f] and m_c (what the gradient needs). ``theta`` (K,) for every cycle, or (C, K): each cycle its own
    weights (a situational reward, method.md section 9)."""
    return _cycle_stats(theta, b, metrics)


def sub_batch(b: Batch, c0: int, c1: int) -> Batch:
    """Cycles c0 .. c1 - 1 of a batch (views, no copies)."""
    n_rows = len(b.features)
    r0 = int(b.starts[c0])
    r1 = int(b.starts[c1]) if c1 < b.n_cycles else n_rows
    d0, d1 = np.searchsorted(b.demo_cycle, [c0, c1])
    padded = b.padded is not None
    return Batch(
        b.features[r0:r1],
        b.distance[r0:r1],
        b.starts[c0:c1] - r0,
        b.demo_rows[d0:d1] - r0,
        b.demo_cycle[d0:d1] - c0,
        b.padded[c0:c1] if padded else None,
        b.padded_distance[c0:c1] if padded else None,
    )


def padded_blocks(features: np.ndarray, distance: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batch.padded and Batch.padded_distance of these cycles: (C, K, n) and (C, n), n the largest cycle (built
    cycle by cycle: a transposed copy each, several times faster than one scattered assignment)."""
    n_rows, k = features.shape
    counts = np.diff(np.append(starts, n_rows)).astype(np.int64)
    n = int(counts.max()) if len(counts) else 0
    fb = np.zeros((len(starts), k, n), dtype=features.dtype)
    dp = np.zeros((len(starts), n), dtype=distance.dtype)
    for i, (r, c) in enumerate(zip(starts, counts, strict=True)):
        fb[i, :, :c] = features[r : r + c].T
        dp[i, :c] = distance[r : r + c]
    return fb, dp


def _cycle_stats(theta: np.ndarray, b: Batch, metrics: bool = True) -> dict[str, np.ndarray]:
    feats = b.features
    th = theta.astype(feats.dtype)
    n_rows, n_cyc = len(feats), b.n_cycles
    counts = np.diff(np.append(b.starts, n_rows))
    d_starts = np.searchsorted(b.demo_cycle, np.arange(n_cyc))
    m = np.diff(np.append(d_starts, len(b.demo_cycle))).astype(np.float64)
    fb = b.padded
    if n_cyc and (fb is not None or np.all(counts == counts[0])):
        # Fast path: cycles of one shape, (C, K, n) padded blocks or equally sized cycles as a (C, n, K) view;
        # batched matrix products, exponentials in place. A padded policy has logit -inf: weight exactly 0.
        n = fb.shape[2] if fb is not None else int(counts[0])
        f3 = None if fb is not None else feats.reshape(n_cyc, n, -1)
        if th.ndim == 2:  # weights per cycle
            logits = np.einsum("cnk,ck->cn", f3, -th) if fb is None else np.einsum("ck,ckn->cn", -th, fb)
        else:
            logits = f3 @ -th if fb is None else -th @ fb
        if fb is not None and np.any(counts != n):
            logits[np.arange(n)[None, :] >= counts[:, None]] = -np.inf
        z = logits.copy() if metrics else logits
        mx = z.max(axis=1, keepdims=True)
        np.subtract(z, mx, out=z)
        np.exp(z, out=z)
        s = z.sum(axis=1)
        e_f = (np.matmul(z[:, None, :], f3)[:, 0, :] if fb is None else np.matmul(fb, z[:, :, None])[:, :, 0]) / s[
            :, None
        ]
        if not metrics:
            return {"e_f": e_f, "m": m}
        dist = b.distance.reshape(n_cyc, n) if fb is None else b.padded_distance
        ed = np.matmul(z[:, None, :], dist[:, :, None])[:, 0, 0] / s
        od = dist[np.arange(n_cyc), np.argmax(logits, axis=1)]  # the optimal policy's (ties: the first)
        log_z = mx[:, 0] + np.log(s)
        # the demonstrations' logits, at their places in the (C, n) layout
        demo_at = b.demo_cycle * n + (b.demo_rows - b.starts[b.demo_cycle])
        ll = np.add.reduceat(logits.reshape(-1)[demo_at], d_starts) - m * log_z
    else:
        if th.ndim == 2:
            logits = -np.einsum("pk,pk->p", feats, th[np.repeat(np.arange(n_cyc), counts)])
        else:
            logits = -(feats @ th)
        p, log_z = segment_softmax(logits, b.starts)
        e_f = np.add.reduceat(p[:, None] * feats, b.starts, axis=0)
        ed = np.add.reduceat(p * b.distance, b.starts)
        ll = np.add.reduceat(logits[b.demo_rows], d_starts) - m * log_z
        od = b.distance[segment_argmax(logits, b.starts)]
    f_d = np.add.reduceat(feats[b.demo_rows], d_starts, axis=0) / m[:, None]
    # E_p[V] - mean V(demonstrations), V = -theta . f
    evd = -(e_f @ th) + f_d @ th if th.ndim == 1 else np.einsum("ck,ck->c", f_d - e_f, th)
    return {"e_f": e_f, "f_d": f_d, "m": m, "ll": ll, "evd": evd, "evd_abs": np.abs(evd), "ed": ed, "od": od}


def gradient(theta: np.ndarray, b: Batch) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Gradient (ascent) of the mean per-demonstration log-likelihood over the batch:
    grad L = sum_c (m_c E_{p_c}[f] - sum_{pi in D_c} f_pi) / sum_c m_c."""
    st = cycle_stats(theta, b, metrics=False)
    g = (st["m"] @ st["e_f"] - b.features[b.demo_rows].sum(axis=0, dtype=np.float64)) / max(st["m"].sum(), 1.0)
    return g, st


def fisher_diagonal(theta: np.ndarray, b: Batch) -> np.ndarray:
    """(K,) the diagonal of the likelihood's Fisher information per demonstration, sum_c m_c Var_{p_c}[f] /
    sum_c m_c: how sharply the data fix each weight (0: the feature does not vary within any policy set)."""
    logits = -(b.features @ theta.astype(b.features.dtype))
    p, _ = segment_softmax(logits, b.starts)
    f = b.features.astype(np.float64)
    e_f = np.add.reduceat(p[:, None] * f, b.starts, axis=0)
    e_f2 = np.add.reduceat(p[:, None] * f * f, b.starts, axis=0)
    m = np.bincount(b.demo_cycle, minlength=b.n_cycles).astype(np.float64)
    return m @ np.maximum(e_f2 - e_f * e_f, 0.0) / max(m.sum(), 1.0)


def log_likelihood(theta: np.ndarray, b: Batch) -> float:
    """Mean log-likelihood per demonstration policy."""
    st = cycle_stats(theta, b)
    return float(st["ll"].sum() / max(st["m"].sum(), 1.0))


class Adam:
    """Adam for gradient ascent with an optional projection onto theta >= 0."""

    def __init__(self, lr: float, beta1: float = 0.9, beta2: float = 0.999, eps: float = 1e-8):
        self.lr, self.b1, self.b2, self.eps = lr, beta1, beta2, eps
        self.m = self.v = None
        self.t = 0

    def step(self, theta: np.ndarray, grad: np.ndarray, nonneg: bool = True) -> np.ndarray:
        if self.m is None:
            self.m, self.v = np.zeros_like(theta), np.zeros_like(theta)
        self.t += 1
        self.m = self.b1 * self.m + (1 - self.b1) * grad
        self.v = self.b2 * self.v + (1 - self.b2) * grad * grad
        mh = self.m / (1 - self.b1**self.t)
        vh = self.v / (1 - self.b2**self.t)
        out = theta + self.lr * mh / (np.sqrt(vh) + self.eps)
        return np.maximum(out, 0.0) if nonneg else out
