"""Test drives in playback on held-out segments, one per reward function (method.md section 7)."""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path

import numpy as np

from drive_irl.config import Config, Weights
from drive_irl.planner_warp.frames import FrameLog
from drive_irl.planner_warp.mpc import execute
from drive_irl.rewards.situational import context_builders, drive_thetas
from drive_irl.world.odometry import Odometry
from drive_irl.world.scenario import Scenario
from drive_irl.world.traffic import hits

from .maxent import segment_softmax
from .record import InputCache, Playback, by_scenario, playback_plan


def evaluate(
    jobs: list[tuple[Scenario, list[str] | None]],
    cfg: Config,
    weights: dict[str, Weights],
    expert: Weights | None,
    device: str = "cpu",
    stride: int = 1,
    max_cycles: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    frames: FrameLog | None = None,
    frames_of: str | None = None,
    batch: int | None = None,
    inputs: InputCache | None = None,
) -> dict[str, dict[str, np.ndarray]]:
    """Per reward function and cycle: distance of the optimal policy to the odometry, expected distance, the
    distance of the closest policy of the reward's own policy set, expected value under the expert reward (all
    distances time-averaged over the horizon, metres), the optimal policy's position error split along and across
    the human's heading (``optimal_along``, ``optimal_across``: :func:`error_split`), whether the optimal policy,
    driven over the horizon at
    sub-step resolution, touches one of the cycle's vehicles (``vehicle_collision``, 1 / 0) or only a replayed
    follower runs into it (``follower_contact``; world.traffic.hits tells them apart), and which cycle it was
    (scenario, demonstration, cycle index, t). Every reward function
    is reported on the same cycles: a cycle that any of them could not plan (no
    valid policy) is left out for all (counted in ``left_out``). ``frames``: every cycle of the reward function
    ``frames_of`` (default: the first) is kept for ``drive-irl render``. ``feature_mean`` (K,): each feature's
    integral averaged over the policies of a cycle and over the cycles (what the weights plot scales by).
    ``batch``: cycles planned per launch sequence (None: from the device's memory); the results are the same.
    ``inputs``: the cycle inputs of earlier playbacks (irl.record.InputCache); the results are the same."""
    horizon = cfg.planner.horizon_s
    plan, _ = playback_plan(jobs, cfg, stride, max_cycles)
    total = sum(len(t) for *_, t in plan) * len(weights)
    keys = (
        "optimal_distance",
        "optimal_along",
        "optimal_across",
        "expected_distance",
        "closest_distance",
        "expected_expert_value",
        "vehicle_collision",
        "follower_contact",
    )
    out = {name: {k: [] for k in keys} for name in weights}
    base = {name: [] for name in BASELINES}
    base_split = {name: ([], []) for name in ("constant_velocity", "ctrv")}
    where: dict[str, list] = {"scenario": [], "demonstration": [], "cycle": [], "t": []}
    theta_e = None if expert is None else expert.as_array().astype(np.float64)
    frames_of = frames_of or next(iter(weights), None)
    feature_sum = {name: 0.0 for name in weights}  # mean feature integral over each cycle's policies, summed
    feature_cycles = dict.fromkeys(weights, 0)
    done = 0
    groups = by_scenario(plan)
    # One planner for every scenario, and one stream of cycles: each cycle under every reward function in turn
    # (they share the cycle's start and vehicle inputs), scenario after scenario, so a batch holds cycles of
    # several reward functions and scenarios.
    names = list(weights)
    builder = context_builders(cfg)
    frame_thetas: dict[int, np.ndarray] = {}  # per demonstration: the weights of frames_of's cycles
    group_items, meta = [], []
    for g, (sc, demos) in enumerate(groups):
        items = [(d, float(t), c) for d, times in demos for c, t in enumerate(times)]
        group_items.append(items)
        for d, times in demos:
            where["scenario"] += [sc.id] * len(times)
            where["demonstration"] += [d.id] * len(times)
            where["cycle"] += list(range(len(times)))
            where["t"] += [float(t) for t in times]
        meta += [(g, name, k) for k in range(len(items)) for name in names]

    def stream():
        """Every cycle under every reward in turn, a demonstration at a time: each reward's weights of its cycles
        (theta_0, or a situational model's theta_c from the cycle's context), computed as the playback asks for
        them (on the host while the device plans the cycles before)."""
        for sc, demos in groups:
            for d, times in demos:
                th = {name: drive_thetas(w, builder, sc, d.odometry, times, d.id) for name, w in weights.items()}
                if frames is not None:  # what frames.h5 keeps of the reward it draws (the stream runs ahead)
                    frame_thetas[id(d)] = th[frames_of]
                for c, t in enumerate(times):
                    for name in names:
                        yield (d, float(t), c, th[name][c])

    closest = [np.full(len(items), np.inf) for items in group_items]
    # the optimal policies are checked for contact where vehicles are uploaded
    among = [bool(sc.vehicles) and cfg.traffic.max_vehicles > 0 for sc, _ in groups]
    pb = Playback([sc for sc, _ in groups], cfg, device, batch, inputs) if meta else None
    # executing the optimal policy needs its actions alone; a figure of the cycles needs every policy's path
    want = {"trajectories": True} if frames is not None else {"selected": True}
    cycles = pb.cycles(stream(), **want) if pb else iter(())
    interrupted = False
    try:
        for (g, name, k), cyc in zip(meta, cycles, strict=True):
            sc = groups[g][0]
            d, t, c = group_items[g][k]
            r = out[name]
            ps, start = cyc.ps, cyc.start
            if frames is not None and name == frames_of:
                tt = t + cfg.planner.transition_s * np.arange(cfg.planner.horizon_steps + 1)
                o = d.odometry.at(np.minimum(tt, d.odometry.t[-1]))
                human = np.stack([o["x"], o["y"]], axis=1)
                frames.add(t, start, ps, human, d.id, name, horizon, sc.id, theta=frame_thetas[id(d)][c])
            done += 1
            if progress:
                progress(done, total)
            if ps.n == 0:
                for key in keys:
                    r[key].append(np.nan)
                continue
            dist = ps.distance.astype(np.float64) / horizon
            feature_sum[name] = feature_sum[name] + ps.features.astype(np.float64).mean(axis=0)
            feature_cycles[name] += 1
            closest[g][k] = min(closest[g][k], float(dist.min()))
            p, _ = segment_softmax(ps.value.astype(np.float64), np.array([0]))
            r["optimal_distance"].append(float(dist[ps.selected]))
            r["expected_distance"].append(float(p @ dist))
            r["closest_distance"].append(float(dist.min()))
            ev = np.nan if theta_e is None else float(p @ -(ps.features.astype(np.float64) @ theta_e))
            r["expected_expert_value"].append(ev)
            seg = execute(ps, start, horizon, cfg)  # index 0: the start, then the sub-step times
            along, across = error_split(seg["x"][1:], seg["y"][1:], d.odometry, t, cfg)
            r["optimal_along"].append(along)
            r["optimal_across"].append(across)
            hit, rear = False, False
            if among[g] and cyc.traffic is not None:
                hit, rear = (bool(h) for h in hits({q: seg[q][1:] for q in ("x", "y", "yaw")}, cyc.traffic, cfg))
            r["vehicle_collision"].append(float(hit))
            r["follower_contact"].append(float(rear))
    except KeyboardInterrupt:  # keep the cycles every reward function finished
        interrupted = True
    n_done = min((len(v) for r in out.values() for v in r.values()), default=0)
    for r in out.values():
        for v in r.values():
            del v[n_done:]
    for v in where.values():
        del v[n_done:]
    left = n_done
    for g, items in enumerate(group_items):
        items, left = items[:left], left - min(left, len(items))
        base["oracle"] += closest[g][: len(items)].tolist()
        for d, t, _c in items:
            for name, turn in (("constant_velocity", False), ("ctrv", True)):
                dist, along, across = extrapolation_scores(d.odometry, t, cfg, turn)
                base[name].append(dist)
                base_split[name][0].append(along)
                base_split[name][1].append(across)
    n = len(where["t"])
    ok = np.ones(n, dtype=bool)
    for r in out.values():
        ok &= np.isfinite(np.asarray(r["optimal_distance"], dtype=np.float64).reshape(n))
    res = {}
    for name, r in out.items():
        res[name] = {k: np.asarray(v, dtype=np.float64).reshape(n)[ok] for k, v in r.items()}
        if theta_e is None:
            res[name]["expected_expert_value"] = np.zeros(0)
        res[name].update({k: np.asarray(v)[ok] for k, v in where.items()})
        res[name]["left_out"] = np.asarray(int(n - ok.sum()))
        res[name]["feature_mean"] = np.asarray(feature_sum[name], dtype=np.float64) / max(feature_cycles[name], 1)
    for name, v in base.items():  # only the columns that have a meaning for a baseline
        res[name] = {"optimal_distance": np.asarray(v, dtype=np.float64).reshape(n)[ok]}
        res[name]["expected_distance"] = res[name]["closest_distance"] = res[name]["optimal_distance"]
        if name in base_split:
            for k, part in zip(("optimal_along", "optimal_across"), base_split[name], strict=True):
                res[name][k] = np.asarray(part, dtype=np.float64).reshape(n)[ok]
        res[name]["expected_expert_value"] = np.zeros(0)
        res[name].update({k: np.asarray(v)[ok] for k, v in where.items()})
        res[name]["left_out"] = np.asarray(int(n - ok.sum()))
    if interrupted:
        raise Interrupted(res)
    return res


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`evaluate`: ``partial`` holds what it returns, over the cycles (in playback order)
    that every reward function had finished."""

    def __init__(self, partial: dict[str, dict[str, np.ndarray]]):
        super().__init__()
        self.partial = partial


BASELINES = ("constant_velocity", "ctrv", "oracle")
"""What every evaluation reports beside the reward functions: the human's state at the cycle's start extrapolated
at constant velocity and heading, or at constant turn rate and velocity (the turn rate from the wheel angle,
v tan(delta) / L), scored by the planner's own projection distance; and the closest policy the planner
proposed in that cycle under any of the evaluated reward functions."""


def substep_offsets(cfg: Config) -> np.ndarray:
    """(H n_sub,) the sub-step times of a cycle after its start [s]."""
    pc = cfg.planner
    return pc.transition_s / pc.substeps * np.arange(1, pc.horizon_steps * pc.substeps + 1)


def _human_over_horizon(odometry: Odometry, t0: float, cfg: Config) -> tuple[dict, np.ndarray]:
    """The human's (x, y, yaw) at the sub-step times of the cycle starting at t0 (the recording's last pose past
    its end), and each sub-step's weight in a time-averaged projection integral (alpha^t dt / horizon)."""
    pc = cfg.planner
    tau = substep_offsets(cfg)
    o = odometry.at(np.minimum(t0 + tau, odometry.t[-1]), ("x", "y", "yaw"))
    return o, pc.projection_discount**tau * (pc.transition_s / pc.substeps) / pc.horizon_s


def _split(x: np.ndarray, y: np.ndarray, o: dict, w: np.ndarray) -> tuple[float, float]:
    ex, ey = np.asarray(x, dtype=np.float64) - o["x"], np.asarray(y, dtype=np.float64) - o["y"]
    c, s = np.cos(o["yaw"]), np.sin(o["yaw"])
    return float(w @ np.abs(ex * c + ey * s)), float(w @ np.abs(-ex * s + ey * c))


def error_split(x: np.ndarray, y: np.ndarray, odometry: Odometry, t0: float, cfg: Config) -> tuple[float, float]:
    """A path's position error against the human (x, y [m] at the sub-step times of the cycle starting at t0),
    split along and across the human's heading, each integrated like the projection distance (sum of alpha^t
    |component| dt over the horizon, without the yaw term) and time-averaged [m]: along is the speed profile's
    share, across the line's. The distance's position term lies between the larger of the two and their sum."""
    return _split(x, y, *_human_over_horizon(odometry, t0, cfg))


def extrapolate(odometry: Odometry, t0: float, cfg: Config, turn: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, yaw) at the sub-step times of the human's start state extrapolated with constant speed and heading,
    or, with ``turn``, constant turn rate (CTRV: v tan(delta) / L)."""
    tau = substep_offsets(cfg)
    s0 = odometry.at(t0)
    x0, y0, yaw0, v0, d0 = (float(s0[k][0]) for k in ("x", "y", "yaw", "v", "delta"))
    w = v0 * np.tan(d0) / cfg.vehicle.wheelbase_m if turn else 0.0
    yaw = yaw0 + w * tau
    if abs(w) > 1e-9:
        x = x0 + v0 / w * (np.sin(yaw) - np.sin(yaw0))
        y = y0 - v0 / w * (np.cos(yaw) - np.cos(yaw0))
    else:
        x, y = x0 + v0 * tau * np.cos(yaw0), y0 + v0 * tau * np.sin(yaw0)
    return x, y, yaw


def extrapolation_scores(odometry: Odometry, t0: float, cfg: Config, turn: bool) -> tuple[float, float, float]:
    """Of :func:`extrapolate`: the time-averaged projection distance [m] (the planner's: sum over sub-steps of
    alpha^t (position error + w_yaw yaw error^2) dt, over the horizon) and its :func:`error_split`."""
    pc = cfg.planner
    tau = substep_offsets(cfg)
    x, y, yaw = extrapolate(odometry, t0, cfg, turn)
    o, w = _human_over_horizon(odometry, t0, cfg)
    dyaw = (yaw - o["yaw"] + np.pi) % (2 * np.pi) - np.pi
    err = np.hypot(x - o["x"], y - o["y"]) + pc.projection_yaw_weight_m * dyaw**2
    dist = float(np.sum(pc.projection_discount**tau * err) * (pc.transition_s / pc.substeps) / pc.horizon_s)
    return (dist, *_split(x, y, o, w))


def extrapolation_distance(odometry: Odometry, t0: float, cfg: Config, turn: bool) -> float:
    """The time-averaged projection distance [m] of :func:`extrapolate` (:func:`extrapolation_scores`)."""
    return extrapolation_scores(odometry, t0, cfg, turn)[0]


def bootstrap_reduction(
    a: np.ndarray, b: np.ndarray, groups: np.ndarray, n_boot: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float]:
    """Paired bootstrap interval of the reduction 1 - mean(a) / mean(b) over cycles, resampling whole groups
    (demonstrations: cycles 0.2 s apart share most of their horizon and are not independent)."""
    keys, inv = np.unique(groups, return_inverse=True)
    sa = np.bincount(inv, weights=a, minlength=len(keys))
    sb = np.bincount(inv, weights=b, minlength=len(keys))
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, len(keys), size=(n_boot, len(keys)))
    red = 1.0 - sa[pick].sum(axis=1) / np.maximum(sb[pick].sum(axis=1), 1e-12)
    lo, hi = np.quantile(red, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def write_per_cycle(path: str | Path, results: dict[str, dict[str, np.ndarray]]) -> None:
    """per_cycle.csv (docs/formats.md): where each cycle is, then every reward's optimal-policy distance, then
    its split along and across the human's heading where there is one; replaced atomically."""
    names = list(results)
    split = [n for n in names if "optimal_along" in results[n]]
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        parts = [f"{n}_{k}" for n in split for k in ("along", "across")]
        w.writerow(["scenario", "demonstration", "cycle", "t", *[f"{n}_distance" for n in names], *parts])
        if names:
            first = results[names[0]]
            for i in range(len(first["t"])):
                w.writerow(
                    [
                        first["scenario"][i],
                        first["demonstration"][i],
                        int(first["cycle"][i]),
                        round(float(first["t"][i]), 3),
                    ]
                    + [round(float(results[n]["optimal_distance"][i]), 6) for n in names]
                    + [round(float(results[n][f"optimal_{k}"][i]), 6) for n in split for k in ("along", "across")]
                )
    tmp.replace(path)


def summarize(results: dict[str, dict[str, np.ndarray]], pairs: dict[str, str] | None = None) -> dict:
    """The summary.json object; ``pairs`` maps a reward function to the one it is compared with. Reductions
    carry a 95 % paired bootstrap interval over demonstrations (``optimal_distance_ci``)."""
    rf = {}
    for name, r in results.items():
        od = r["optimal_distance"]
        rf[name] = {
            "cycles": int(len(od)),
            "mean_optimal_distance": float(od.mean()) if len(od) else None,
            "std_optimal_distance": float(od.std()) if len(od) else None,
            "mean_expected_distance": float(r["expected_distance"].mean()) if len(od) else None,
        }
        if "optimal_along" in r:
            rf[name]["mean_optimal_along"] = float(r["optimal_along"].mean()) if len(od) else None
            rf[name]["mean_optimal_across"] = float(r["optimal_across"].mean()) if len(od) else None
        if "closest_distance" in r:
            rf[name]["mean_closest_distance"] = float(r["closest_distance"].mean()) if len(od) else None
        if "vehicle_collision" in r:
            rf[name]["vehicle_collision_cycles"] = int(np.sum(r["vehicle_collision"]))
            rf[name]["follower_contact_cycles"] = int(np.sum(r["follower_contact"]))
        if len(r["expected_expert_value"]):
            rf[name]["mean_expected_expert_value"] = float(r["expected_expert_value"].mean())
    if pairs is None:
        pairs = {n: n[4:] for n in results if n.startswith("irl_") and n[4:] in results}
        # a situational model (sit_X) against the linear IRL result it modulates (irl_X)
        pairs |= {n: f"irl_{n[4:]}" for n in results if n.startswith("sit_") and f"irl_{n[4:]}" in results}
    red = {}
    for a, b in pairs.items():
        ma, mb = rf[a]["mean_optimal_distance"], rf[b]["mean_optimal_distance"]
        if ma is not None and mb:
            groups = _groups(results[a])
            red[a] = {
                "vs": b,
                "optimal_distance": 1.0 - ma / mb,
                "optimal_distance_ci": list(
                    bootstrap_reduction(results[a]["optimal_distance"], results[b]["optimal_distance"], groups)
                ),
                "expected_distance": 1.0 - rf[a]["mean_expected_distance"] / rf[b]["mean_expected_distance"],
                "demonstrations": int(len(np.unique(groups))),
            }
    out = {"reward_functions": rf, "reductions": red, "baselines": [b for b in BASELINES if b in results]}
    first = next(iter(results.values()), None)
    if first is not None and "scenario" in first:
        out["cycles_left_out"] = int(first["left_out"])
        out["per_scenario"] = {
            sc: {n: float(r["optimal_distance"][first["scenario"] == sc].mean()) for n, r in results.items()}
            for sc in dict.fromkeys(first["scenario"].tolist())
        }
    return out


def _groups(r: dict[str, np.ndarray]) -> np.ndarray:
    if "scenario" not in r:
        return np.zeros(len(r["optimal_distance"]), dtype=np.int64)
    return np.char.add(np.char.add(r["scenario"].astype(str), "/"), r["demonstration"].astype(str))
