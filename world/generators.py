"""Built-in scenario generators, deterministic from a seed: ``straight``, ``curvy``, ``urban`` and ``highway``
(traffic).

Each carries a drive of the synthetic human driver (planner_warp/driver.py) long enough for at least 300
planning cycles (60 s at the default 0.2 s period) plus the planner's horizon."""

from __future__ import annotations

import math

import numpy as np

from drive_irl.config import DriverStyle
from drive_irl.errors import InputError

from .odometry import Odometry
from .scenario import ConflictArea, Lane, Scenario, StopLine, Vehicle

KINDS = ("straight", "curvy", "urban", "highway")


def _offset(c: np.ndarray, d: float) -> np.ndarray:
    """Polyline shifted by d [m] to its left."""
    t = np.gradient(c, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = np.stack([-t[:, 1], t[:, 0]], axis=1)
    return c + d * n


def straight(
    seed: int = 0, length_m: float = 1500.0, lanes: int = 3, width_m: float = 3.5, speed_limit_mps: float = 22.0
) -> Scenario:
    """A multi-lane straight segment, all lanes in one direction; the rightmost is preferred."""
    rng = np.random.default_rng(seed)
    yaw = float(rng.uniform(-0.2, 0.2))
    s = np.arange(0.0, length_m + 1e-9, 5.0)
    base = np.stack([s * math.cos(yaw), s * math.sin(yaw)], axis=1)
    ls = []
    for i in range(lanes):
        c = _offset(base, i * width_m)
        left = f"lane{i + 1}" if i + 1 < lanes else None
        right = f"lane{i - 1}" if i > 0 else None
        ls.append(
            Lane(
                f"lane{i}",
                c,
                np.full(len(c), width_m),
                speed_limit_mps,
                cost=0.0 if i == 0 else 0.25,
                left_neighbor=left,
                right_neighbor=right,
            )
        )
    edges = (_offset(base, -width_m / 2), _offset(base, (lanes - 0.5) * width_m))
    return Scenario(f"straight-{seed}", tuple(ls), edges, meta={"generator": "straight", "seed": seed})


def _curvy_centerline(rng: np.random.Generator, length_m: float, kappa_max: float) -> np.ndarray:
    """Straights, clothoid-like ramps (linear curvature) and arcs with alternating turn direction."""
    ds = 1.0
    kappas = [0.0] * 40
    sign = float(rng.choice([-1.0, 1.0]))
    while len(kappas) * ds < length_m:
        # An S-bend: a curve and its mirror image, so the road winds but keeps its overall heading.
        k = sign * rng.uniform(0.4, 1.0) * kappa_max
        ramp = int(rng.uniform(15, 30) / ds)
        arc = int(rng.uniform(10, 35) / ds)
        for kk in (k, -k):
            kappas += list(np.linspace(0, kk, ramp)) + [kk] * arc + list(np.linspace(kk, 0, ramp))
            kappas += [0.0] * int(rng.uniform(10, 40) / ds)
        sign = float(rng.choice([-1.0, 1.0]))
    kap = np.asarray(kappas[: int(length_m / ds) + 1])
    yaw = np.concatenate([[0.0], np.cumsum(kap[:-1] * ds)])
    x = np.concatenate([[0.0], np.cumsum(np.cos(yaw[:-1]) * ds)])
    y = np.concatenate([[0.0], np.cumsum(np.sin(yaw[:-1]) * ds)])
    return np.stack([x, y], axis=1)


def curvy(
    seed: int = 0,
    length_m: float = 900.0,
    width_m: float = 3.5,
    speed_limit_mps: float = 16.0,
    kappa_max: float = 1.0 / 25.0,
) -> Scenario:
    """A two-way rural road of arcs and clothoid-like transitions, curvature up to 1/25 m (a tight urban curve)."""
    rng = np.random.default_rng(seed)
    c = _curvy_centerline(rng, length_m, kappa_max)
    right = _offset(c, -width_m / 2)  # driving lane (right of the road's axis)
    left = _offset(c, width_m / 2)[::-1].copy()  # oncoming lane
    lanes = (
        Lane("lane0", right, np.full(len(right), width_m), speed_limit_mps, cost=0.0, left_neighbor="lane1"),
        Lane("lane1", left, np.full(len(left), width_m), speed_limit_mps, cost=1.0, left_neighbor="lane0"),
    )
    edges = (_offset(c, -width_m), _offset(c, width_m))
    return Scenario(f"curvy-{seed}", lanes, edges, meta={"generator": "curvy", "seed": seed})


def urban(seed: int = 0, length_m: float = 800.0, width_m: float = 3.25, speed_limit_mps: float = 13.9) -> Scenario:
    """A two-lane street (one lane each way) with a crosswalk and a stop line with a red phase."""
    rng = np.random.default_rng(seed)
    s = np.arange(0.0, length_m + 1e-9, 2.0)
    bend = float(rng.uniform(-1, 1)) * 0.0008
    base = np.stack([s, bend * (s - length_m / 2) ** 2 / 2.0], axis=1)
    right = _offset(base, -width_m / 2)
    left = _offset(base, width_m / 2)[::-1].copy()
    lanes = (
        Lane("lane0", right, np.full(len(right), width_m), speed_limit_mps, cost=0.0, left_neighbor="lane1"),
        Lane("lane1", left, np.full(len(left), width_m), speed_limit_mps, cost=1.0, left_neighbor="lane0"),
    )
    edges = (_offset(base, -width_m), _offset(base, width_m))

    def at(sq: float) -> tuple[np.ndarray, np.ndarray]:
        i = int(np.searchsorted(s, sq))
        t = base[min(i + 1, len(s) - 1)] - base[max(i - 1, 0)]
        t /= np.linalg.norm(t)
        return base[i], np.array([-t[1], t[0]])

    s_cw = float(rng.uniform(0.25, 0.35)) * length_m
    p, n = at(s_cw)
    t = np.array([n[1], -n[0]])
    cw = np.array(
        [
            p - 2 * t - (width_m + 0.5) * n,
            p + 2 * t - (width_m + 0.5) * n,
            p + 2 * t + (width_m + 0.5) * n,
            p - 2 * t + (width_m + 0.5) * n,
        ]
    )
    s_stop = float(rng.uniform(0.45, 0.55)) * length_m
    p, n = at(s_stop)
    line = np.array([p - width_m * n, p])
    red_start = float(rng.uniform(20.0, 24.0))
    stop = StopLine("stop0", line, ((red_start, red_start + 30.0),), math.atan2(-n[0], n[1]))
    return Scenario(
        f"urban-{seed}",
        lanes,
        edges,
        (ConflictArea("crosswalk0", cw),),
        (stop,),
        meta={"generator": "urban", "seed": seed},
    )


def _lead_profile(rng: np.random.Generator, v_cruise: float, duration_s: float, dt: float) -> np.ndarray:
    """Speeds [m/s] every dt of a lead vehicle: cruise, a slow-down, stop-and-go, in a seeded order."""
    phases = ["cruise", "slow", "cruise", "stop_go", "cruise"]
    if rng.random() < 0.5:
        phases[1], phases[3] = phases[3], phases[1]
    v, out = v_cruise, []
    for ph in phases:
        n = int(rng.uniform(8.0, 14.0) / dt)
        if ph == "cruise":
            target = [v_cruise * rng.uniform(0.9, 1.05)] * n
        elif ph == "slow":
            low = v_cruise * rng.uniform(0.35, 0.55)
            target = [low] * n
        else:  # stop-and-go: to a standstill, wait, go, twice
            target = ([0.0] * (n // 2) + [v_cruise * 0.5] * (n // 2)) * 2
        for vt in target:
            step = 1.5 * dt if vt > v else 2.5 * dt  # [m/s per step] smooth acceleration and braking
            v = min(v + step, vt) if vt > v else max(v - step, vt)
            out.append(v)
    n_all = int(duration_s / dt) + 1
    out += [out[-1]] * max(0, n_all - len(out))
    return np.asarray(out[:n_all])


def _lane_vehicle(vid: str, base, yaw, lateral, s0, speeds, dt, length, width) -> Vehicle:
    """A vehicle driving along a straight lane (``lateral`` [m] left of ``base``) from arc s0 at ``speeds``."""
    c, s_ = math.cos(yaw), math.sin(yaw)
    t = dt * np.arange(len(speeds))
    s = s0 + np.concatenate([[0.0], np.cumsum(0.5 * (speeds[1:] + speeds[:-1]) * dt)])
    x = base[0] + s * c - lateral * s_
    y = base[1] + s * s_ + lateral * c
    cols = {"t": t, "x": x, "y": y, "yaw": np.full(len(t), yaw), "v": speeds}
    return Vehicle(vid, length, width, Odometry.from_columns(cols, vid))


def highway(
    seed: int = 0,
    length_m: float = 1500.0,
    lanes: int = 3,
    width_m: float = 3.5,
    speed_limit_mps: float = 25.0,
    duration_s: float = 120.0,
) -> Scenario:
    """The straight multi-lane road with traffic: a lead vehicle in the preferred lane that cruises, slows down
    and goes stop-and-go (seeded order and speeds), and streams of vehicles in the other lanes, each lane at its
    own speed. The vehicles are scripted (they do not react)."""
    sc = straight(seed, length_m, lanes, width_m, speed_limit_mps)
    rng = np.random.default_rng(seed + 7)
    base = sc.lanes[0].centerline[0]
    d = sc.lanes[0].centerline[-1] - base
    yaw = math.atan2(d[1], d[0])
    dt = 0.1
    n = int(duration_s / dt) + 1
    sizes = lambda: (float(rng.uniform(4.2, 5.2)), float(rng.uniform(1.7, 2.0)))  # noqa: E731
    lead = _lead_profile(rng, 0.8 * speed_limit_mps, duration_s, dt)
    vehicles = [_lane_vehicle("lead", base, yaw, 0.0, float(rng.uniform(35.0, 50.0)), lead, dt, *sizes())]
    for lane in range(1, lanes):
        v_lane = speed_limit_mps * float(rng.uniform(0.6, 0.75) if lane == 1 else rng.uniform(0.85, 1.0))
        s0 = float(rng.uniform(-250.0, -150.0))
        k = 0
        while s0 < length_m * 0.7:
            vehicles.append(
                _lane_vehicle(f"lane{lane}-{k}", base, yaw, lane * width_m, s0, np.full(n, v_lane), dt, *sizes())
            )
            s0 += float(rng.uniform(35.0, 80.0))
            k += 1
    meta = {**sc.meta, "generator": "highway"}
    return Scenario(f"highway-{seed}", sc.lanes, sc.road_edges, vehicles=tuple(vehicles), meta=meta)


def make(
    kind: str, seed: int = 0, with_demo: bool = True, styles: tuple[DriverStyle, ...] | None = None, **kw
) -> Scenario:
    """Generate a built-in scenario; ``with_demo`` adds one drive per driver style."""
    gens = {"straight": straight, "curvy": curvy, "urban": urban, "highway": highway}
    if kind not in gens:
        raise InputError(f"unknown scenario kind {kind!r}; choose one of {', '.join(KINDS)}")
    sc = gens[kind](seed, **kw)
    if not with_demo:
        return sc
    from dataclasses import replace

    from .driver import drive
    from .driver_preview import drive_preview
    from .driver_traffic import drive_traffic

    styles = styles or (DriverStyle(),)
    model = {"pursuit": drive, "preview": drive_preview}
    # in traffic every style drives the traffic model (car following and lane changes)
    pick = (lambda st: drive_traffic) if sc.vehicles else (lambda st: model[st.model])  # noqa: E731
    names = [st.name for st in styles]
    ids = [f"human-{n}" if names.count(n) == 1 else f"human-{n}-{names[:i].count(n) + 1}" for i, n in enumerate(names)]
    demos = tuple(pick(st)(sc, st, seed=seed * 1000 + i, demo_id=ids[i]) for i, st in enumerate(styles))
    return replace(sc, demonstrations=demos)
