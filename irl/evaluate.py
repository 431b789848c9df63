"""Test drives in playback on held-out segments, one per reward function (method.md section 7)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from drive_irl.config import Config, Weights
from drive_irl.world.scenario import Scenario

from .maxent import segment_softmax
from .record import Playback, playback_plan


def evaluate(
    jobs: list[tuple[Scenario, list[str] | None]],
    cfg: Config,
    weights: dict[str, Weights],
    expert: Weights | None,
    device: str = "cpu",
    stride: int = 1,
    max_cycles: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, dict[str, np.ndarray]]:
    """Per reward function and cycle: distance of the optimal policy to the odometry, expected distance,
    expected value under the expert reward (all distances time-averaged over the horizon, metres)."""
    horizon = cfg.planner.horizon_s
    plan, _ = playback_plan(jobs, cfg, stride, max_cycles)
    total = sum(len(t) for *_, t in plan) * len(weights)
    out = {
        name: {"optimal_distance": [], "expected_distance": [], "expected_expert_value": [], "t": []}
        for name in weights
    }
    theta_e = None if expert is None else expert.as_array().astype(np.float64)
    done = 0
    pb = None
    for sc, d, times in plan:
        if pb is None or pb.sc is not sc:  # one map and planner per scenario, shared by its demonstrations
            pb = Playback(sc, cfg, device)
        for name, w in weights.items():
            th = w.as_array()
            for c, t in enumerate(times):
                ps, _ = pb.cycle(d, float(t), c, th)
                r = out[name]
                if ps.n == 0:
                    continue
                dist = ps.distance.astype(np.float64) / horizon
                p, _ = segment_softmax(ps.value.astype(np.float64), np.array([0]))
                r["optimal_distance"].append(float(dist[ps.selected]))
                r["expected_distance"].append(float(p @ dist))
                if theta_e is not None:
                    r["expected_expert_value"].append(float(p @ -(ps.features.astype(np.float64) @ theta_e)))
                r["t"].append(float(t))
                done += 1
                if progress:
                    progress(done, total)
    return {n: {k: np.asarray(v) for k, v in r.items()} for n, r in out.items()}


def summarize(results: dict[str, dict[str, np.ndarray]], pairs: dict[str, str] | None = None) -> dict:
    """The summary.json object; ``pairs`` maps a reward function to the one it is compared with."""
    rf = {}
    for name, r in results.items():
        od = r["optimal_distance"]
        rf[name] = {
            "cycles": int(len(od)),
            "mean_optimal_distance": float(od.mean()) if len(od) else None,
            "std_optimal_distance": float(od.std()) if len(od) else None,
            "mean_expected_distance": float(r["expected_distance"].mean()) if len(od) else None,
        }
        if len(r["expected_expert_value"]):
            rf[name]["mean_expected_expert_value"] = float(r["expected_expert_value"].mean())
    if pairs is None:
        pairs = {n: n[4:] for n in results if n.startswith("irl_") and n[4:] in results}
    red = {}
    for a, b in pairs.items():
        ma, mb = rf[a]["mean_optimal_distance"], rf[b]["mean_optimal_distance"]
        if ma is not None and mb:
            red[a] = {
                "vs": b,
                "optimal_distance": 1.0 - ma / mb,
                "expected_distance": 1.0 - rf[a]["mean_expected_distance"] / rf[b]["mean_expected_distance"],
            }
    return {"reward_functions": rf, "reductions": red}
