"""A synthetic human driver, deliberately not the planner: pure-pursuit path tracking with a personal lateral
offset and look-ahead, speed tracking with comfortable acceleration, curve speed from a lateral-acceleration
preference, stops at red stop lines, slows to yield at crosswalks, and smooth (Ornstein-Uhlenbeck) random
variation of offset and speed."""

from __future__ import annotations

import math

import numpy as np

from drive_irl.config import DriverStyle, VehicleConfig

from .maps import lane_curvature
from .odometry import Odometry
from .scenario import Demonstration, Lane, Scenario
from .vehicle import bicycle_step


class _Path:
    def __init__(self, lane: Lane):
        c = lane.centerline
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
        n = max(2, int(s[-1] / 0.5) + 1)
        self.s = np.linspace(0, s[-1], n)
        self.p = np.stack([np.interp(self.s, s, c[:, 0]), np.interp(self.s, s, c[:, 1])], axis=1)
        t = np.gradient(self.p, axis=0)
        self.t = t / np.linalg.norm(t, axis=1, keepdims=True)
        self.n = np.stack([-self.t[:, 1], self.t[:, 0]], axis=1)
        self.kappa = lane_curvature(self.p, 8.0)
        self.length = float(self.s[-1])

    def project(self, xy: np.ndarray, hint: int) -> int:
        lo, hi = max(0, hint - 40), min(len(self.s), hint + 200)
        return lo + int(np.argmin(np.sum((self.p[lo:hi] - xy) ** 2, axis=1)))

    def index(self, s: float) -> int:
        return int(np.clip(np.searchsorted(self.s, s), 0, len(self.s) - 1))

    def arc(self, xy: np.ndarray) -> float:
        return float(self.s[int(np.argmin(np.sum((self.p - xy) ** 2, axis=1)))])


def start_on_lane(sc: Scenario, style: DriverStyle, lane_id: str | None):
    """A synthetic driver's lane (the lowest cost, or ``lane_id``), its path, and the start 5 m along it:
    (lane, path, path index, x, y, yaw, v)."""
    lane = next((ln for ln in sc.lanes if ln.id == lane_id), None) if lane_id else min(sc.lanes, key=lambda ln: ln.cost)
    path = _Path(lane)
    i = path.index(5.0)
    x, y = path.p[i] + style.lateral_offset_m * path.n[i]
    yaw = math.atan2(path.t[i, 1], path.t[i, 0])
    v = min(
        style.speed_factor * lane.speed_limit_mps, math.sqrt(style.lat_accel_pref_mps2 / max(abs(path.kappa[i]), 1e-6))
    )
    return lane, path, i, x, y, yaw, v


def as_demonstration(rows: list[tuple], demo_id: str, style: DriverStyle) -> Demonstration:
    """Recorded rows (t, x, y, yaw, v, a, delta) as a Demonstration."""
    arr = np.asarray(rows)
    cols = {n: arr[:, k] for k, n in enumerate(("t", "x", "y", "yaw", "v", "a", "delta"))}
    return Demonstration(demo_id, Odometry.from_columns(cols, demo_id), style.name)


def drive(
    sc: Scenario,
    style: DriverStyle,
    seed: int = 0,
    demo_id: str = "human",
    lane_id: str | None = None,
    vehicle: VehicleConfig | None = None,
    dt: float = 0.05,
    record_dt: float = 0.1,
    max_time_s: float = 120.0,
    end_margin_m: float = 25.0,
) -> Demonstration:
    """Drive the preferred lane (lowest cost, or ``lane_id``) of ``sc`` from its start to near its end."""
    veh = vehicle or VehicleConfig()
    lane, path, i, x, y, yaw, v = start_on_lane(sc, style, lane_id)
    rng = np.random.default_rng(seed)
    L = veh.wheelbase_m
    stops = [(path.arc(s.points.mean(axis=0)), s) for s in sc.stop_lines]
    crossings = []
    for ca in sc.conflict_areas:
        ss = [path.arc(pt) for pt in ca.polygon]
        crossings.append((min(ss), max(ss)))
    a, delta = 0.0, 0.0
    n_off = n_v = 0.0
    rows = []
    t = 0.0
    next_rec = 0.0
    committed: set[int] = set()
    while t <= max_time_s:
        i = path.project(np.array([x, y]), i)
        s_now = float(path.s[i])
        if s_now > path.length - end_margin_m:
            break
        if t >= next_rec - 1e-9:
            rows.append((t, x, y, yaw, v, a, delta))
            next_rec += record_dt
        # smooth random variation (Ornstein-Uhlenbeck)
        k = dt / style.noise_tau_s
        n_off += -k * n_off + style.noise_offset_m * math.sqrt(2 * k) * rng.standard_normal()
        n_v += -k * n_v + style.noise_speed_mps * math.sqrt(2 * k) * rng.standard_normal()
        # --- speed: free speed, then every target ahead (curve, red stop line, crosswalk) at distance d with
        # speed vc asks for the constant deceleration (vc^2 - v^2) / 2d; the strongest request wins.
        v_free = style.speed_factor * lane.speed_limit_mps + n_v
        a_des = style.speed_gain_1ps * (v_free - v)
        targets: list[tuple[float, float]] = []
        j_end = path.index(s_now + max(40.0, 4.0 * v))
        for jj in range(i, j_end, 4):
            vc = math.sqrt(style.lat_accel_pref_mps2 / max(abs(path.kappa[jj]), 1e-6))
            targets.append((float(path.s[jj]) - s_now - 2.0, vc))
        for k_s, (s_line, line) in enumerate(stops):
            d = s_line - s_now - 1.5  # stop with the reference point 1.5 m before the line
            if d < -0.5 or k_s in committed or not line.is_red(t):
                continue
            if d < v * v / (2 * veh.decel_max_mps2 * 0.8) - 0.5:
                committed.add(k_s)  # turned red too late to stop: drive on
                continue
            targets.append((d, 0.0))
        for s0, s1 in crossings:
            if s_now < s1:
                targets.append((s0 - s_now, style.crosswalk_speed_mps))
        for d, vc in targets:
            need = (vc * vc - v * v) / (2.0 * max(d, 0.3))
            stop_near = vc == 0.0 and d < 8.0  # close to a red line: keep braking to the stop
            if v > vc and (need < -0.4 * style.decel_comfort_mps2 or stop_near):  # brake once it is needed
                a_des = min(a_des, 1.15 * need)
            elif d <= 0.0:
                a_des = min(a_des, style.speed_gain_1ps * (vc - v))
        a_des = float(np.clip(a_des, -veh.decel_max_mps2 * 0.8, style.accel_comfort_mps2))
        if v < 0.3 and any(vc == 0.0 and d < 3.0 for d, vc in targets):
            a_des = -1.0  # hold at the line
        a += float(np.clip(a_des - a, -veh.jerk_max_mps3 * 0.5 * dt, veh.jerk_max_mps3 * 0.5 * dt))
        # --- steering: pure pursuit to a look-ahead point shifted by the personal offset
        ld = style.lookahead_base_m + style.lookahead_gain_s * v
        j = path.index(s_now + ld)
        off = style.lateral_offset_m + n_off
        tx, ty = path.p[j] + off * path.n[j]
        alpha = math.atan2(ty - y, tx - x) - yaw
        alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
        d_des = math.atan(2 * L * math.sin(alpha) / max(ld, 1e-3))
        d_des = float(np.clip(d_des, -veh.wheel_angle_max_rad, veh.wheel_angle_max_rad))
        rate = veh.steering_rate_max_radps * 0.5 * dt
        d_new = delta + float(np.clip(d_des - delta, -rate, rate))
        # --- integrate (same kinematic model as the planner, midpoint rule)
        v_new = max(v + a * dt, 0.0)
        if v_new == 0.0:
            a = 0.0
        x, y, yaw = bicycle_step(x, y, yaw, 0.5 * (v + v_new), 0.5 * (delta + d_new), L, dt)
        v, delta = v_new, d_new
        t += dt
    return as_demonstration(rows, demo_id, style)
