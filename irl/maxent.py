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


def cycle_stats(theta: np.ndarray, b: Batch) -> dict[str, np.ndarray]:
    """Per cycle: E_p[f] (C, K), demo mean features (C, K), log-likelihood, EVD, ED, m_c.

    p_c(pi | theta) = exp(-theta . f_pi) / Z_c;  ln p = -theta . f - ln Z;
    EVD_c = |E_p[V] - mean_{pi in D} V(pi)| with V = -theta . f;  ED_c = sum_pi p(pi) d(pi).
    Every cycle of the batch must hold at least one demonstration (demo_cycle sorted)."""
    feats = b.features
    th = theta.astype(feats.dtype)
    n_rows, n_cyc = len(feats), b.n_cycles
    counts = np.diff(np.append(b.starts, n_rows))
    if n_cyc and np.all(counts == counts[0]):
        # Fast path: equally sized cycles are a (C, n, K) view; batched matrix products, no copies.
        f3 = feats.reshape(n_cyc, counts[0], -1)
        logits = -(f3 @ th)
        mx = logits.max(axis=1, keepdims=True)
        z = np.exp(logits - mx)
        s = z.sum(axis=1, keepdims=True)
        p3 = z / s
        log_z = (mx + np.log(s))[:, 0]
        e_f = (p3[:, None, :] @ f3)[:, 0, :]
        ed = (p3 * b.distance.reshape(n_cyc, counts[0])).sum(axis=1)
        logits = logits.reshape(-1)
    else:
        logits = -(feats @ th)
        p, log_z = segment_softmax(logits, b.starts)
        e_f = np.add.reduceat(p[:, None] * feats, b.starts, axis=0)
        ed = np.add.reduceat(p * b.distance, b.starts)
    d_starts = np.searchsorted(b.demo_cycle, np.arange(n_cyc))
    m = np.diff(np.append(d_starts, len(b.demo_cycle))).astype(np.float64)
    f_d = np.add.reduceat(feats[b.demo_rows], d_starts, axis=0) / m[:, None]
    ll = np.add.reduceat(logits[b.demo_rows], d_starts) - m * log_z
    ev = -(e_f @ th)
    v_d = -(f_d @ th)
    return {"e_f": e_f, "f_d": f_d, "m": m, "ll": ll, "evd": np.abs(ev - v_d), "ed": ed}


def gradient(theta: np.ndarray, b: Batch) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Gradient (ascent) of the mean per-demonstration log-likelihood over the batch:
    grad L = sum_c (m_c E_{p_c}[f] - sum_{pi in D_c} f_pi) / sum_c m_c."""
    st = cycle_stats(theta, b)
    g = (st["m"][:, None] * (st["e_f"] - st["f_d"])).sum(axis=0) / max(st["m"].sum(), 1.0)
    return g, st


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
        mh = self.m / (1 - self.b1 ** self.t)
        vh = self.v / (1 - self.b2 ** self.t)
        out = theta + self.lr * mh / (np.sqrt(vh) + self.eps)
        return np.maximum(out, 0.0) if nonneg else out
