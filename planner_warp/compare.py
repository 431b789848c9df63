"""How alike two policy sets of the same cycle are (one device against another, or against the NumPy reference).

Pruning keeps the best state of each (x, y, yaw, v) cell, so a state that moves across a cell border by a float32
rounding difference can win or lose its cell and change every descendant. Two devices that round transcendental
functions differently therefore agree exactly in the first layers and, in a large cycle, may part further down;
:func:`layer_shares` shows where (``python tools/cuda_match_check.py``)."""

from __future__ import annotations

import numpy as np

from .planner import PolicySet

STATE_TOL = 2e-3
"""[m, rad, m/s] largest difference of two states counted as the same"""


def _states(ps: PolicySet, layer: int, slots: np.ndarray | None = None) -> np.ndarray:
    cols = [ps.nodes[k][layer] for k in ("x", "y", "yaw", "v")]
    return np.stack([c[slots] if slots is not None else c[: ps.counts[layer]] for c in cols], axis=1)


def _nearest(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For every row of a: the index of the nearest row of b (max-norm) and that distance."""
    d = np.abs(a[:, None, :] - b[None, :, :]).max(axis=2)
    j = d.argmin(axis=1)
    return j, d[np.arange(len(j)), j]


def twin_share(a: PolicySet, b: PolicySet, rtol: float = 2e-3, atol: float = 2e-4) -> float:
    """Share of a's policies with a twin in b: the same end state (within STATE_TOL) and the same features, value
    and projection distance (within atol + rtol |b|)."""
    last = a.paths.shape[1] - 1
    j, d = _nearest(_states(a, last, a.paths[:, last]), _states(b, last, b.paths[:, last]))

    def close(x, y):
        x, y = np.atleast_2d(x.T).T, np.atleast_2d(y.T).T
        return np.all(np.abs(x - y) <= atol + rtol * np.abs(y), axis=1)

    same = (d < STATE_TOL) & close(a.features, b.features[j]) & close(a.value, b.value[j])
    return float(np.mean(same & close(a.distance, b.distance[j])))


def layer_shares(a: PolicySet, b: PolicySet) -> list[float]:
    """Per layer 1..H: the share of a's kept states with a twin (within STATE_TOL) among b's kept states."""
    out = []
    for t in range(1, len(a.counts)):
        _, d = _nearest(_states(a, t), _states(b, t))
        out.append(float(np.mean(d < STATE_TOL)))
    return out
