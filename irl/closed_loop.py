"""Closed-loop evaluation (``drive-irl evaluate --closed-loop``): each reward drives each test demonstration
itself, from the human's first recorded state for as long as the human was recorded, replanning every period
(``plan``'s loop), among the other vehicles (``[traffic] agents``: replayed or reacting) and, as in playback, the
stop lines the other recorded cars imply; the drive is scored against the human's own drive at the same times.
Where playback asks how close each cycle's plan comes to the next 4 s of the human, this asks where the reward
takes the car when nobody puts it back on the human's track."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import replace

import numpy as np

from drive_irl.config import Config, Weights
from drive_irl.irl.record import PlannerPool, side_planners, start_from_odometry
from drive_irl.planner_warp.mpc import drive_closed_loop, summarize
from drive_irl.planner_warp.planner import Planner
from drive_irl.rewards.situational import closed_loop_weights, is_situational
from drive_irl.world.context import ContextBuilder
from drive_irl.world.maps import RoadMap
from drive_irl.world.scenario import Demonstration, Scenario
from drive_irl.world.signals import SignalEvidence
from drive_irl.world.traffic import overlapping_at

DRIVE_KEYS = (
    "scenario",
    "demonstration",
    "reward",
    "seconds",
    "mean_distance_m",
    "final_distance_m",
    "max_distance_m",
    "common_seconds",
    "common_mean_distance_m",
    "collision_cycles",
    "fallback_cycles",
    "offroad_events",
    "agents_held_back",
    "stopped",
)
"""per_drive.csv's columns: the drive's seconds against the human, its distance to the human's position at the
same times (mean, at the end, largest), the seconds every reward drove this demonstration (the shortest of its
drives: one that reaches the end of the road sooner ends sooner) and the mean distance over them, the cycles in
which it touched a vehicle, the cycles without a valid policy, the cycles it left the road, the vehicles it held
back (agents = idm) and why the drive ended"""


def drive_against_human(
    sc: Scenario,
    demo: Demonstration,
    planner: Planner,
    fmap: RoadMap,
    cfg: Config,
    weights,
    signals: SignalEvidence | None,
    max_cycles: int | None = None,
) -> dict:
    """One closed-loop drive from ``demo``'s first state for its recorded duration, scored against it (``_t``,
    ``_d``: the scored times [s] from the start and the distances [m] at them)."""
    od = demo.odometry
    period = cfg.planner.period_s
    cycles = max(1, int((float(od.t[-1]) - float(od.t[0])) / period + 1e-9))
    if max_cycles is not None:
        cycles = min(cycles, max_cycles)
    one = replace(sc, demonstrations=(demo, *(d for d in sc.demonstrations if d.id != demo.id)))
    res = drive_closed_loop(one, fmap, cfg, weights, planner, cycles=cycles, t_start=float(od.t[0]), signals=signals)
    if res.interrupted:  # Ctrl-C: a drive cut short is no drive to score
        raise KeyboardInterrupt
    s = summarize(res, cfg, str(planner.device))
    tr = res.trajectory()
    inside = tr[:, 0] <= float(od.t[-1]) + 1e-9
    h = od.at(tr[inside, 0], ("x", "y"))
    d = np.hypot(tr[inside, 1] - h["x"], tr[inside, 2] - h["y"])
    return {
        "scenario": sc.id,
        "demonstration": demo.id,
        "_t": tr[inside, 0] - tr[0, 0],
        "_d": d,
        "seconds": float(tr[inside, 0][-1] - tr[0, 0]),
        "mean_distance_m": float(d.mean()),
        "final_distance_m": float(d[-1]),
        "max_distance_m": float(d.max()),
        "collision_cycles": s["vehicle_collision_cycles"],
        "fallback_cycles": s["fallback_cycles"],
        "offroad_events": s["offroad_events"],
        "agents_held_back": s.get("agents_held_back", 0),
        "stopped": res.stopped,
    }


def evaluate_closed_loop(
    jobs: list[tuple[Scenario, list[str] | None]],
    cfg: Config,
    weights: dict[str, Weights],
    device: str = "cpu",
    min_seconds: float = 1.0,
    max_cycles: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    rows: list[dict] | None = None,
    left_out: list[str] | None = None,
    threads: int | None = None,
) -> tuple[list[dict], list[str]]:
    """Every reward's closed-loop drive of every demonstration recorded for at least ``min_seconds`` (``jobs``:
    (scenario, demonstration ids or None for all)): one row per drive (:data:`DRIVE_KEYS`), and the
    demonstrations left out (SCENARIO/ID) because their recorded car starts overlapping another vehicle. A
    follower that runs into the ego counts as a collision, as in ``plan``. ``rows`` and ``left_out``, when
    given, are filled as the work goes (a demonstration's rows once all its rewards have driven it), so that a
    caller interrupted keeps what was finished. On the CPU the drives run side by side in ``threads`` threads
    (None: one a core, irl.record.side_planners), a planner each; every drive is the one a single planner
    drives."""
    cfg = replace(cfg, traffic=replace(cfg.traffic, ignore_followers=False))
    tc = cfg.traffic
    todo = []
    for sc, ids in jobs:
        demos = [d for d in sc.demonstrations if (ids is None or d.id in ids)]
        todo.append((sc, [d for d in demos if d.odometry.duration_s >= min_seconds]))
    total = sum(len(ds) for _, ds in todo) * len(weights)
    rows = [] if rows is None else rows
    left_out = [] if left_out is None else left_out
    for sc, demos in todo:
        # a recorded car that starts overlapping another vehicle (NGSIM's tracking) collides whatever it does:
        # left out, as playback records such a cycle without demonstration
        for d in list(demos):
            t0 = float(d.odometry.t[0])
            if sc.vehicles and overlapping_at(sc.vehicles, start_from_odometry(d, t0), t0, cfg, exclude=d.id):
                left_out.append(f"{sc.id}/{d.id}")
                demos.remove(d)
                total -= len(weights)
        if not demos:
            continue
        signals = (
            SignalEvidence(sc.vehicles, tc) if tc.infer_stop_lines and tc.max_stop_lines > 0 and sc.vehicles else None
        )
        extra = tc.max_stop_lines if signals is not None and signals.stops else 0
        fmap, planners = scenario_planners(sc, cfg, device, extra, threads)
        for drives in drive_all(sc, demos, fmap, planners, cfg, weights, signals, max_cycles):
            rows += common_span(drives)
            if progress:
                progress(len(rows), total)
    return rows, left_out


def scenario_planners(
    sc: Scenario, cfg: Config, device: str, extra: int, threads: int | None
) -> tuple[RoadMap, list[Planner]]:
    """The scenario's map, a planner for it and, on the CPU, one more a thread (irl.record.side_planners)."""
    fmap = RoadMap(sc, cfg.features)
    first = Planner(cfg, fmap, sc.stop_lines, device, extra_stops=extra)
    more = side_planners(first, lambda: Planner(cfg, fmap, sc.stop_lines, device, extra_stops=extra), threads)
    return fmap, [first, *more]


def drive_all(
    sc: Scenario,
    demos: list[Demonstration],
    fmap: RoadMap,
    planners: list[Planner],
    cfg: Config,
    weights: dict[str, Weights],
    signals: SignalEvidence | None,
    max_cycles: int | None,
) -> Iterator[list[dict]]:
    """Every reward's drive of every demonstration, handed to the next free planner in threads (a planner
    each); yields each demonstration's drives, in order, once all its rewards have driven it."""

    def drive(p: Planner, demo: Demonstration, name: str, w: np.ndarray) -> dict:
        return {"reward": name, **drive_against_human(sc, demo, p, fmap, cfg, w, signals, max_cycles)}

    with PlannerPool(planners, "closed-loop") as pool:
        builder = None
        if any(is_situational(w) for w in weights.values()):
            builder = ContextBuilder(sc, cfg, fmap, signals)
        futures = [
            [pool.submit(drive, d, n, closed_loop_weights(w, builder, d.id)) for n, w in weights.items()] for d in demos
        ]
        for demo_futures in futures:
            yield [f.result() for f in demo_futures]


def common_span(drives: list[dict]) -> list[dict]:
    """One demonstration's drives (one per reward, with ``_t`` and ``_d``) scored also over the time all of them
    drove (``common_seconds``, ``common_mean_distance_m``), in DRIVE_KEYS order."""
    common = min(float(r["_t"][-1]) for r in drives)
    out = []
    for r in drives:
        mean = float(r["_d"][r["_t"] <= common + 1e-9].mean())
        r = {**r, "common_seconds": common, "common_mean_distance_m": mean}
        out.append({k: r[k] for k in DRIVE_KEYS})
    return out


def summarize_drives(rows: list[dict], names: list[str]) -> dict:
    """Per reward: drives, the mean of each drive's mean and final distance to the human and of its mean over the
    time every reward drove (with those seconds' sum), and the sums of the counts; the same drives for every
    reward."""
    out = {}
    for n in names:
        r = [x for x in rows if x["reward"] == n]
        out[n] = {
            "drives": len(r),
            "seconds": float(sum(x["seconds"] for x in r)),
            "mean_distance_m": float(np.mean([x["mean_distance_m"] for x in r])) if r else float("nan"),
            "mean_final_distance_m": float(np.mean([x["final_distance_m"] for x in r])) if r else float("nan"),
            "common_seconds": float(sum(x["common_seconds"] for x in r)),
            "mean_common_distance_m": float(np.mean([x["common_mean_distance_m"] for x in r])) if r else float("nan"),
            "collision_drives": int(sum(x["collision_cycles"] > 0 for x in r)),
            "fallback_cycles": int(sum(x["fallback_cycles"] for x in r)),
            "offroad_events": int(sum(x["offroad_events"] for x in r)),
            "agents_held_back": int(sum(x["agents_held_back"] for x in r)),
        }
    return out
