"""``drive-irl diagnose``: how far a linear reward can bring the planner's choice to the human on recorded
policy sets, before any learning.

For every cycle of the buffers the policy set is fixed (as recorded), so the distance of the optimal policy under
any weights theta is cheap to compute: argmin_pi theta . f(pi). Three figures per buffer set:
- the best policy in the sets (what a perfect reward function could reach: the demonstration's distance);
- the optimal policy under given weights (the recording weights, and any others);
- the best linear reward found by a direct, derivative-free search of theta (seeded hill climbing in log space)
  on half of the cycles, and its distance on the other half. Where this ceiling stays far above the best policy,
  the features cannot express what the human does on these roads; no IRL objective will close that gap.
Beside them, per feature and averaged over the cycles, the integrals of the policy closest to the human, of the
optimal policy under each weights, and the mean and spread within a policy set (``features``): where the optimal
policy and the closest one part, the reward weighs that feature otherwise than the human's choice does (a
MaxEnt reward matches the demonstrations' features in expectation over the set, and its optimum can lie far
from that expectation, for example much smoother than the human).
The policy set itself depends on the weights that pruned it, so this is an estimate for nearby weights."""

from __future__ import annotations

import json
from collections.abc import Callable

import numpy as np

from drive_irl.config import Weights, set_mask
from drive_irl.errors import InputError
from drive_irl.layout import FEATURE_NAMES, K, X
from drive_irl.rewards.situational import is_situational

from .buffer import Buffer


class PolicySets:
    """Every cycle's policies of some buffers, padded to one (C, n_max) array; padding never wins."""

    def __init__(self, buffers: list[Buffer]):
        feats, dists, ctx = [], [], []
        for b in buffers:
            h = b.horizon_s
            for f, d, _ in b.valid_cycles():
                feats.append(f.astype(np.float64))
                dists.append(d.astype(np.float64) / h)
            ctx.append(b.valid_contexts())
        self.ctx = np.concatenate(ctx) if ctx else np.zeros((0, X), np.float32)
        """(C, X) each cycle's context (NaN rows: recorded without)"""
        if not feats:
            raise InputError("the buffers hold no cycle with a valid policy")
        n_max = max(len(d) for d in dists)
        self.f = np.zeros((len(feats), n_max, K))
        self.d = np.zeros((len(feats), n_max))
        self.pad = np.ones((len(feats), n_max), dtype=bool)
        for i, (f, d) in enumerate(zip(feats, dists, strict=True)):
            self.f[i, : len(d)], self.d[i, : len(d)], self.pad[i, : len(d)] = f, d, False

    @property
    def n(self) -> int:
        return len(self.f)

    def least(self, score: np.ndarray, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Each cycle's (of ``rows``) policy of least ``score`` ((cycles, n_max), padding never; ties: the first)."""
        return np.argmin(np.where(self.pad[rows], np.inf, score), axis=1)

    def optimal(self, theta: np.ndarray, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Each cycle's best-valued policy under theta ((K,), or (cycles, K): each cycle its own)."""
        if theta.ndim == 2:
            return self.least(np.einsum("cnk,ck->cn", self.f[rows], theta), rows)
        return self.least(self.f[rows] @ theta, rows)

    def reward_optimal(self, w) -> np.ndarray:
        """Each cycle's best-valued policy under linear weights or a situational model (its cycles' contexts)."""
        if is_situational(w):
            if np.isnan(self.ctx).any():
                raise InputError("the buffers hold cycles recorded without contexts; a situational model needs them")
            return self.optimal(w.thetas(self.ctx).astype(np.float64))
        return self.optimal(w.as_array().astype(np.float64))

    def per_cycle_ceiling(self, feature_set: str, cycles: np.ndarray, candidates: int = 64) -> dict:
        """The per-cycle linear ceiling on ``cycles``: in each, the closest policy to the human that some theta >= 0
        over the feature set makes optimal (a linear program per candidate, closest first: theta . (f_i - f_j) <= 0
        for every policy j, sum theta = 1), at most ``candidates`` tried (beyond: the distance of the last
        candidate tried, a bound from below, counted in ``capped``)."""
        from scipy.optimize import linprog

        idx = np.flatnonzero(set_mask(feature_set))
        dist, tried, capped = [], 0, 0
        for c in cycles:
            ok = ~self.pad[c]
            f, d = self.f[c][ok][:, idx], self.d[c][ok]
            got = None
            for i in np.argsort(d, kind="stable")[:candidates]:
                tried += 1
                r = linprog(
                    np.zeros(len(idx)), A_ub=f[i] - f, b_ub=np.zeros(len(f)), A_eq=np.ones((1, len(idx))), b_eq=[1.0],
                    bounds=(0, None), method="highs",
                )  # fmt: skip
                if r.status == 0:
                    got = float(d[i])
                    break
            if got is None:
                capped += 1
                got = float(d[np.argsort(d, kind="stable")[min(candidates, len(d)) - 1]])
            dist.append(got)
        return {"cycles": int(len(cycles)), "distance": float(np.mean(dist)) if dist else float("nan"),
                "linear_programs": tried, "capped": capped, "candidates": candidates}  # fmt: skip

    def optimal_distance(self, theta: np.ndarray, rows: np.ndarray | slice = slice(None)) -> float:
        """Mean distance [m] of each cycle's best-valued policy under theta."""
        best = self.optimal(theta, rows)
        return float(self.d[rows][np.arange(len(best)), best].mean())

    def best_distance(self) -> float:
        return float(np.where(self.pad, np.inf, self.d).min(axis=1).mean())

    def distance_of(self, policy: np.ndarray) -> float:
        """Mean distance [m] of one policy per cycle (indices, every cycle)."""
        return float(self.d[np.arange(self.n), policy].mean())

    def features_of(self, policy: np.ndarray) -> np.ndarray:
        """(K,) the feature integrals of one policy per cycle (indices, every cycle), averaged over cycles."""
        return self.f[np.arange(self.n), policy].mean(axis=0)

    def set_features(self) -> tuple[np.ndarray, np.ndarray]:
        """(K,) each cycle's mean feature integrals over its policies and (K,) their standard deviation within
        the cycle, both averaged over cycles."""
        w = (~self.pad)[..., None].astype(np.float64)
        n = w.sum(axis=1)
        mean = (self.f * w).sum(axis=1) / n
        var = (((self.f - mean[:, None, :]) ** 2) * w).sum(axis=1) / n
        return mean.mean(axis=0), np.sqrt(var).mean(axis=0)


def feature_gaps(profile: dict, name: str, top: int = 3) -> list[tuple[str, float, float, float]]:
    """The ``top`` features in which the optimal policy of weights ``name`` differs most from the closest policy,
    in units of the features' spread within a cycle: (feature, optimal, closest, set mean), largest first."""
    opt, close = profile["optimal"][name], profile["closest_policy"]
    spread, mean = profile["policy_set_spread"], profile["policy_set_mean"]
    z = {k: abs(opt[k] - close[k]) / spread[k] for k in FEATURE_NAMES if spread[k] > 1e-9}
    order = sorted(z, key=z.get, reverse=True)[:top]
    return [(k, opt[k], close[k], mean[k]) for k in order if z[k] > 0]


def describe_gaps(profile: dict, name: str) -> str:
    """:func:`feature_gaps` in words ("" where there are none): feature, optimal against closest (set mean)."""
    return "; ".join(f"{k} {o:.3g} against {c:.3g} (set mean {m:.3g})" for k, o, c, m in feature_gaps(profile, name))


def search(
    ps: PolicySets,
    starts: list[np.ndarray],
    rows: np.ndarray,
    iterations: int,
    seed: int,
    progress: Callable[[int, int], None] | None = None,
    feature_set: str = "style",
    restarts: int = 1,
) -> np.ndarray:
    """Derivative-free hill climbing on theta >= 0 over the weights of a feature set: each step scales a random
    third of them by exp(N(0, 0.7)) (and sometimes sets one to 0); kept when the optimal-policy distance on
    ``rows`` falls. The first climb starts from the best of ``starts``; each of the other ``restarts`` - 1 from
    weights drawn log-normally (exp(N(0, 1.5)) each, a weight set to 0 stays 0 within a climb); the best end
    of all of them is returned. ``progress`` counts the steps of all climbs."""
    rng = np.random.default_rng(seed)
    mask = set_mask(feature_set)
    idx = np.flatnonzero(mask)
    total = iterations * restarts
    best_all, bd_all = None, np.inf
    for r in range(restarts):
        if r == 0:
            best = min(starts, key=lambda t: ps.optimal_distance(t * mask, rows)).astype(np.float64) * mask
        else:
            best = np.exp(rng.normal(0.0, 1.5, K)) * mask
        best = np.where(mask & (best <= 0), 1e-3 * max(float(best.max()), 1e-3), best)
        bd = ps.optimal_distance(best, rows)
        for it in range(iterations):
            step = np.zeros(K)
            step[idx] = rng.normal(0.0, 0.7, len(idx)) * (rng.random(len(idx)) < 0.3)
            cand = best * np.exp(step)
            if rng.random() < 0.1:
                cand[idx[rng.integers(len(idx))]] = 0.0
            dd = ps.optimal_distance(cand, rows)
            if dd < bd:
                best, bd = cand, dd
            if progress:
                progress(r * iterations + it + 1, total)
        if bd < bd_all:
            best_all, bd_all = best, bd
    return best_all / max(float(best_all.max()), 1e-12)


def diagnose(
    buffers: list[Buffer],
    weights: dict[str, Weights],
    iterations: int = 600,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
    feature_set: str = "style",
    restarts: int = 1,
    per_cycle: int = 0,
) -> dict:
    """The figures of the module's docstring; ``weights`` may hold situational models (scored with each cycle's
    own weights). ``per_cycle``: the per-cycle linear ceiling (PolicySets.per_cycle_ceiling) on that many
    cycles spread evenly over the buffers (0: not computed)."""
    ps = PolicySets(buffers)
    ws = dict(weights)
    for i, b in enumerate(buffers):
        rec = np.asarray(json.loads(b.attrs["recording_weights"]), dtype=np.float64)
        if rec.shape == (K,) and not any(np.allclose(rec, w.as_array()) for w in ws.values()):
            ws[f"recording_{i}" if len(buffers) > 1 else "recording"] = Weights.from_array(rec)
    fit, hold = np.arange(0, ps.n, 2), np.arange(1, ps.n, 2)
    if len(hold) == 0:
        hold = fit
    theta = search(
        ps,
        [w.as_array().astype(np.float64) for w in ws.values()] or [np.ones(K)],
        fit,
        iterations,
        seed,
        progress,
        feature_set,
        restarts,
    )
    named = lambda v: dict(zip(FEATURE_NAMES, (float(x) for x in v), strict=True))  # noqa: E731
    set_mean, set_spread = ps.set_features()
    best = {n: ps.reward_optimal(w) for n, w in ws.items()}
    every = max(1, ps.n // max(per_cycle, 1)) if per_cycle else 0
    return {
        "cycles": ps.n,
        "best_policy_distance": ps.best_distance(),
        "optimal_distance": {n: ps.distance_of(i) for n, i in best.items()},
        "features": {
            "closest_policy": named(ps.features_of(ps.least(ps.d))),
            "optimal": {n: named(ps.features_of(i)) for n, i in best.items()},
            "policy_set_mean": named(set_mean),
            "policy_set_spread": named(set_spread),
        },
        "linear_ceiling": {
            "fit_cycles": int(len(fit)),
            "fit_distance": ps.optimal_distance(theta, fit),
            "held_out_distance": ps.optimal_distance(theta, hold),
            "all_distance": ps.optimal_distance(theta),
            "weights": dict(zip(FEATURE_NAMES, (float(x) for x in theta), strict=True)),
            "iterations": iterations,
            "restarts": restarts,
            "seed": seed,
            "feature_set": feature_set,
        },
        "per_cycle_ceiling": ps.per_cycle_ceiling(feature_set, np.arange(0, ps.n, every)[:per_cycle])
        if per_cycle
        else None,
    }
