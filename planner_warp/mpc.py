"""Closed-loop driving (model-predictive control): plan, execute the selected policy for one period, plan again
from the reached state (the previous policy initializes the next cycle). A cycle that finds no valid policy
drives on along the plan it was following while that is still clear (:func:`rest_is_clear`), else brakes."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from drive_irl.config import Config
from drive_irl.layout import CH_DRIVABLE
from drive_irl.world.agents import ReactiveTraffic
from drive_irl.world.maps import FeatureMap, RoadMap
from drive_irl.world.scenario import Scenario
from drive_irl.world.signals import SignalEvidence
from drive_irl.world.traffic import TrafficInputs, VehicleIndex, gaps, overlapping_at, traffic_inputs
from drive_irl.world.traffic import hits as vehicle_hits
from drive_irl.world.vehicle import integrate_transition

from .frames import FrameLog
from .planner import STATE_KEYS, Planner, PolicySet
from .stop_lines import cycle_stop_lines

MAX_CYCLES = 5000
"""cycles a drive without --cycles runs at most (1,000 s at the default 0.2 s period)"""
STALL_S = 60.0  # [s] a drive without --cycles ends when the car moved less than STALL_M in this long
STALL_M = 1.0  # [m]
END_M = 30.0  # [m] a drive ends when less road than this (or than a horizon at the current speed) lies ahead


@dataclass
class ClosedLoopResult:
    rows: list[list[float]] = field(default_factory=list)
    """driven path at sub-step resolution: t, x, y, yaw, v, a, delta"""
    cycles: list[dict] = field(default_factory=list)
    figure_cycle: int = -1
    figure_policy_set: PolicySet | None = None
    interrupted: bool = False
    reached_end: bool = False
    stopped: str = ""
    """why the drive ended: 'end of the road', 'left the map', 'no progress', 'cycle limit', 'interrupted'"""
    agents: ReactiveTraffic | None = None
    """the other vehicles as they drove, with ``[traffic] agents = "idm"``"""

    def trajectory(self) -> np.ndarray:
        return np.asarray(self.rows, dtype=np.float64).reshape(-1, 7)


def start_state(sc: Scenario, t0: float = 0.0) -> dict:
    """The first demonstration's state at t0, or the preferred lane's start at 80 % of its speed limit."""
    if sc.demonstrations:
        s = sc.demonstrations[0].odometry.at(t0)
        return {k: float(s[k][0]) for k in STATE_KEYS}
    lane = min(sc.lanes, key=lambda ln: ln.cost)
    c = lane.centerline
    d = c[1] - c[0]
    return {
        "x": float(c[0, 0]),
        "y": float(c[0, 1]),
        "yaw": float(np.arctan2(d[1], d[0])),
        "v": 0.8 * lane.speed_limit_mps,
        "a": 0.0,
        "delta": 0.0,
    }


def human_at(sc: Scenario, t: float, cfg: Config) -> np.ndarray | None:
    """(H+1, 2) the first demonstration's positions at a cycle's node times, None beyond its odometry."""
    if not sc.demonstrations:
        return None
    od = sc.demonstrations[0].odometry
    tt = t + cfg.planner.transition_s * np.arange(cfg.planner.horizon_steps + 1)
    if tt[0] < od.t[0] or tt[-1] > od.t[-1]:
        return None
    s = od.at(tt)
    return np.stack([s["x"], s["y"]], axis=1)


def execute(ps: PolicySet, state: dict, duration: float, cfg: Config) -> dict[str, np.ndarray]:
    """Sub-step states (t from 0) of the selected policy (or the fallback) over ``duration`` seconds."""
    pc = cfg.planner
    if ps.fallback:
        s = ps.fallback_states
        acts = [(float(s[i + 1, 4]), float(s[i + 1, 5])) for i in range(len(s) - 1)]
    else:
        acts = ps.actions(ps.selected)
    out = {k: [np.array([state[k]])] for k in STATE_KEYS}
    out["t"] = [np.array([0.0])]
    s = dict(state)
    left, t_base = duration, 0.0
    for a1, d1 in acts:
        if left <= 1e-9:
            break
        seg = integrate_transition(
            s,
            a1,
            d1,
            pc.transition_s,
            pc.substeps,
            cfg.vehicle.wheelbase_m,
            until=min(left, pc.transition_s) if left < pc.transition_s else None,
        )
        for k in STATE_KEYS:
            out[k].append(seg[k][1:])
        out["t"].append(t_base + seg["t"][1:])
        s = {k: float(seg[k][-1]) for k in STATE_KEYS}
        t_base += float(seg["t"][-1])
        left -= float(seg["t"][-1])
    return {k: np.concatenate(v) for k, v in out.items()}


def plan_rest(plan: dict[str, np.ndarray], since: float) -> dict[str, np.ndarray]:
    """The sub-step states of an executed plan (times from its cycle's start) from ``since`` seconds into it on,
    times from then (index 0: the state at ``since``)."""
    i = int(np.searchsorted(plan["t"], since - 1e-9))
    out = {k: v[i:] for k, v in plan.items()}
    out["t"] = out["t"] - since
    return out


def first_period(plan: dict[str, np.ndarray], period: float, cfg: Config) -> dict[str, np.ndarray]:
    """The sub-step states of a plan (times from now) over one period, as :func:`execute` cuts it."""
    n = max(1, int(round(period / (cfg.planner.transition_s / cfg.planner.substeps))))
    return {k: v[: n + 1] for k, v in plan.items()}


def node_path(rest: dict[str, np.ndarray], cfg: Config) -> np.ndarray:
    """(H+1, 2) positions of a plan's rest at the node times from now (NaN past its end), as a frame draws it."""
    pc = cfg.planner
    out = np.full((pc.horizon_steps + 1, 2), np.nan)
    idx = np.arange(0, len(rest["x"]), pc.substeps)[: pc.horizon_steps + 1]
    out[: len(idx), 0], out[: len(idx), 1] = rest["x"][idx], rest["y"][idx]
    return out


def rest_is_clear(
    rest: dict[str, np.ndarray],
    t: float,
    period: float,
    sc: Scenario,
    traffic: TrafficInputs | None,
    fmap: FeatureMap,
    cfg: Config,
    stops: np.ndarray | None = None,
) -> bool:
    """Whether the rest of an earlier plan (:func:`plan_rest`, from scenario time t) can still be driven when no policy
    of the cycle at t is valid: it holds at least one period, stays on drivable cells, touches none of the vehicles
    the planner sees (its rule, :func:`drive_irl.world.traffic.hits`) and no stop line (the scenario's, or one of
    the cycle's inferred ``stops``) is red while it lasts. Its speed and steering stayed within the limits when it
    was planned."""
    if rest["t"][-1] < period - 1e-9:
        return False
    if np.any(fmap.sample(rest["x"][1:], rest["y"][1:])[..., CH_DRIVABLE] < 0.5):
        return False
    t_end = t + float(rest["t"][-1])
    if any(a <= t_end and b >= t for line in sc.stop_lines for a, b in line.red or ((-1e9, 1e9),)):
        return False
    if stops is not None and np.any((stops[:, 5] <= t_end) & (stops[:, 6] >= t)):  # the cycle's inferred lines
        return False
    if traffic is not None and traffic.n:
        ego = {k: rest[k][1:] for k in ("x", "y", "yaw")}
        collisions, _followers = vehicle_hits(ego, traffic, cfg)
        return not collisions
    return True


def drive_closed_loop(
    sc: Scenario,
    fmap: FeatureMap | RoadMap,
    cfg: Config,
    weights: np.ndarray | Callable[[float, list, tuple | None], np.ndarray],
    planner: Planner,
    cycles: int | None = None,
    period_s: float | None = None,
    figure_cycle: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    t_start: float = 0.0,
    frames: FrameLog | None = None,
    signals: SignalEvidence | None = None,
) -> ClosedLoopResult:
    """Drive ``sc`` from its first demonstration's state at ``t_start`` (its recorded car out of the traffic).
    ``signals``: the stop lines the other recorded cars imply join each cycle, as in playback (the planner needs
    ``extra_stops`` for them). ``weights``: (K,) for every cycle, or a function of the cycle's start time, the
    rows driven so far (t and STATE_KEYS each, the last the cycle's start) and the other vehicles as they drove
    (the reactive agents' tracks so far; None: their recordings) giving each cycle its own (a situational
    reward)."""
    period = period_s or cfg.planner.period_s
    lane = min(sc.lanes, key=lambda ln: ln.cost)
    end = lane.centerline[-1]
    max_cycles = cycles if cycles is not None else MAX_CYCLES
    fig_c = figure_cycle if figure_cycle is not None else min(max_cycles - 1, 40)
    res = ClosedLoopResult()
    state = start_state(sc, t_start)
    t = t_start
    res.rows.append([t] + [state[k] for k in STATE_KEYS])
    back = int(round(STALL_S / period))  # cycles in STALL_S
    ends: list[tuple[float, float]] = [(state["x"], state["y"])]
    ego_id = sc.demonstrations[0].id if sc.demonstrations else None  # its own recorded car is not traffic
    agents = ReactiveTraffic(sc.vehicles, cfg, ego_id) if sc.vehicles and cfg.traffic.agents == "idm" else None
    index = VehicleIndex(sc.vehicles, cfg.planner.horizon_s) if sc.vehicles and agents is None else None
    res.agents = agents
    plan: dict[str, np.ndarray] | None = None  # the last selected policy's sub-step states, from its cycle at plan_t
    plan_t = t
    try:
        for c in range(max_cycles):
            t_wall = time.perf_counter()
            traffic = None
            if agents is not None:  # the reactive agents as they are now
                traffic = agents.inputs(state, t)
            elif sc.vehicles:
                traffic = traffic_inputs(sc.vehicles, state, t, cfg, exclude=ego_id, index=index)
            # (with [traffic] max_vehicles = 0 the planner sees none; the metrics still count what it hits)
            stops = None
            if signals is not None and signals.stops:
                stops = cycle_stop_lines(signals, ego_id or "", state, t, cfg)
            if callable(weights):
                theta = weights(t, res.rows, tuple(agents.driven()) if agents is not None else None)
            else:
                theta = weights
            ps = planner.plan(state, theta, t0=t, cycle=c, traffic=traffic, stops=stops)
            ms = (time.perf_counter() - t_wall) * 1e3
            kept = False  # no valid policy, but the rest of the plan driven so far is still clear: drive on it
            if ps.fallback and plan is not None:
                rest = plan_rest(plan, t - plan_t)
                kept = rest_is_clear(rest, t, period, sc, traffic, planner.fmap, cfg, stops)
            if kept:
                seg = first_period(rest, period, cfg)
            elif ps.fallback:
                seg, plan = execute(ps, state, period, cfg), None
            else:  # the selected policy over its horizon: this period of it is driven, the rest kept
                plan, plan_t = execute(ps, state, cfg.planner.horizon_s, cfg), t
                seg = first_period(plan, period, cfg)
            if frames is not None:
                frames.add(
                    t,
                    state,
                    ps,
                    human_at(sc, t, cfg),
                    horizon_s=cfg.planner.horizon_s,
                    scenario=sc.id,
                    kept_xy=node_path(rest, cfg) if kept else None,
                    theta=theta,
                )
            hits, gap, thw, agents_ms = [], math.inf, math.inf, None
            if sc.vehicles:  # every vehicle at the period's sample times, in one call (agents: as they react)
                if agents is not None:
                    t_agents = time.perf_counter()
                    here = agents.advance(t, seg)
                    agents_ms = (time.perf_counter() - t_agents) * 1e3
                else:
                    here = index.poses_at(t + seg["t"][1:].astype(np.float64), exclude=ego_id)
                for i in range(1, len(seg["t"])):
                    pose = {k: float(seg[k][i]) for k in STATE_KEYS}
                    ts = t + float(seg["t"][i])
                    hits += overlapping_at(sc.vehicles, pose, ts, cfg, here=here[i - 1])
                    g, h = gaps(sc.vehicles, pose, ts, cfg, here=here[i - 1])
                    gap, thw = min(gap, g), min(thw, h)
            # the executed period lies within the cycle's reach: on the map the planner holds (its window of a
            # large road), the same cells as the road's, with no rasterization in the loop
            drv = planner.fmap.sample(seg["x"][1:], seg["y"][1:])[..., CH_DRIVABLE]
            kappa = np.tan(seg["delta"]) / cfg.vehicle.wheelbase_m
            alat = seg["v"] ** 2 * kappa
            limit = bool(
                np.any(np.abs(alat) > cfg.vehicle.lat_accel_max_mps2 * 1.05)
                or np.any(seg["a"] > cfg.vehicle.accel_max_mps2 + 1e-3)
                or np.any(seg["a"] < -cfg.vehicle.decel_max_mps2 - 1e-3)
            )
            res.cycles.append(
                {
                    "cycle": c,
                    "t": round(t, 4),
                    "policies": ps.n,
                    "valid_share": float(ps.valid_candidates[-1] / max(ps.candidates[-1], 1)),
                    "selected_value": float(ps.value[ps.selected]) if not ps.fallback else None,
                    "fallback": bool(ps.fallback),
                    "kept_plan": kept,
                    "offroad": bool(np.any(drv < 0.5)),
                    "limit": limit,
                    "vehicle_collision": sorted(set(hits)),
                    "min_gap_m": round(gap, 3) if math.isfinite(gap) else None,
                    "min_thw_s": round(thw, 3) if math.isfinite(thw) else None,
                    "plan_ms": round(ms, 3),
                    "agents_ms": None if agents_ms is None else round(agents_ms, 3),
                }
            )
            if c == fig_c:
                res.figure_cycle, res.figure_policy_set = c, ps
            for i in range(1, len(seg["t"])):
                res.rows.append([t + float(seg["t"][i])] + [float(seg[k][i]) for k in STATE_KEYS])
            state = {k: float(seg[k][-1]) for k in STATE_KEYS}
            t += period
            if progress:
                progress(c + 1, max_cycles)
            # the road ahead must hold a horizon at the current speed: closer to its end every policy leaves the
            # map, and the braking fallback would stop in the lane of replayed cars that cannot react
            reach = max(END_M, state["v"] * cfg.planner.horizon_s)
            if np.hypot(state["x"] - end[0], state["y"] - end[1]) < reach:
                res.reached_end, res.stopped = True, "end of the road"
                break
            if not fmap.contains(state["x"], state["y"]):
                res.reached_end, res.stopped = True, "left the map"
                break
            ends.append((state["x"], state["y"]))  # ends[i]: the position after i cycles
            if cycles is None and c + 1 >= back and math.dist(ends[-1], ends[c + 1 - back]) < STALL_M:
                res.stopped = f"no progress: moved less than {STALL_M:g} m in {STALL_S:g} s"
                break
        else:
            res.stopped = f"cycle limit ({max_cycles})" if cycles is None else f"{max_cycles} cycles"
    except KeyboardInterrupt:
        res.interrupted, res.stopped = True, "interrupted"
    if res.figure_policy_set is None and res.cycles:
        res.figure_cycle = len(res.cycles) - 1
    return res


def summarize(res: ClosedLoopResult, cfg: Config, device: str) -> dict:
    traj = res.trajectory()
    cyc = res.cycles
    out = {
        "cycles": len(cyc),
        "median_valid_policies": float(np.median([c["policies"] for c in cyc])) if cyc else 0.0,
        "median_valid_share": float(np.median([c["valid_share"] for c in cyc])) if cyc else 0.0,
        "fallback_cycles": int(sum(c["fallback"] for c in cyc)),
        "kept_plan_cycles": int(sum(c.get("kept_plan", False) for c in cyc)),
        "offroad_events": int(sum(c["offroad"] for c in cyc)),
        "limit_events": int(sum(c["limit"] for c in cyc)),
        "vehicle_collision_cycles": int(sum(bool(c["vehicle_collision"]) for c in cyc)),
        "min_gap_m": min((c["min_gap_m"] for c in cyc if c["min_gap_m"] is not None), default=None),
        "min_thw_s": min((c["min_thw_s"] for c in cyc if c["min_thw_s"] is not None), default=None),
        "median_cycle_ms": float(np.median([c["plan_ms"] for c in cyc[1:] or cyc])) if cyc else 0.0,
        "device": device,
        "reached_end": res.reached_end,
        "interrupted": res.interrupted,
        "stopped": res.stopped,
        "agents": cfg.traffic.agents,
    }
    if res.agents is not None:
        delays = [ag.tau for ag in res.agents.agents]
        out["agents_held_back"] = int(sum(d > 0.0 for d in delays))
        out["max_agent_delay_s"] = round(max(delays, default=0.0), 3)
        out["median_agents_ms"] = float(np.median([c["agents_ms"] for c in cyc if c["agents_ms"] is not None] or [0.0]))
    if len(traj) > 3:
        t, v, a, d = traj[:, 0], traj[:, 4], traj[:, 5], traj[:, 6]
        dt = np.maximum(np.diff(t), 1e-9)
        jerk = np.diff(a) / dt
        alat = v**2 * np.tan(d) / cfg.vehicle.wheelbase_m
        out.update(
            {
                "distance_m": float(np.sum(np.hypot(np.diff(traj[:, 1]), np.diff(traj[:, 2])))),
                "duration_s": float(t[-1] - t[0]),
                "mean_speed_mps": float(v.mean()),
                "min_speed_mps": float(v.min()),
                "max_abs_accel_mps2": float(np.abs(a).max()),
                "rms_jerk_mps3": float(np.sqrt(np.mean(jerk**2))),
                "max_abs_jerk_mps3": float(np.abs(jerk).max()),
                "max_abs_lat_accel_mps2": float(np.abs(alat).max()),
            }
        )
    return out
