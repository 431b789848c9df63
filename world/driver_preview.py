"""A second synthetic human driver, written independently of the first (world/driver.py) so that learning is
judged on a driver model it was not tuned on: Stanley steering of the front axle towards a line offset from the
lane centre (shifted towards a curve's inside by ``curve_cut_m``), and Intelligent Driver Model (IDM) speed control
towards a previewed speed profile (the speed limit share, every curve ahead within comfortable braking, a red stop
line as a standing obstacle, a crosswalk's yielding speed), with smooth random variation of speed and line."""

from __future__ import annotations

import math

import numpy as np

from drive_irl.config import DriverStyle, VehicleConfig

from .driver import as_demonstration, start_on_lane
from .scenario import Demonstration, Scenario
from .vehicle import bicycle_step

CUT_CURVATURE = 1.0 / 50.0  # [1/m] curvature at which the line is shifted by the whole curve_cut_m
IDM_DELTA = 4.0  # the IDM's free-road exponent
IDM_GAP_M = 2.0  # [m] standstill gap to a red stop line
IDM_HEADWAY_S = 1.2  # [s] time gap to a red stop line
STANLEY_GAIN = 1.5  # [1/s] cross-track gain (rad per m/s of lateral error rate)


def drive_preview(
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
    b = style.decel_comfort_mps2
    stops = [(path.arc(s.points.mean(axis=0)), s) for s in sc.stop_lines]
    crossings = [min(path.arc(pt) for pt in ca.polygon) for ca in sc.conflict_areas]
    curve_v = np.sqrt(style.lat_accel_pref_mps2 / np.maximum(np.abs(path.kappa), 1e-6))
    a = delta = 0.0
    n_off = n_v = 0.0
    rows, t, next_rec = [], 0.0, 0.0
    passed: set[int] = set()
    while t <= max_time_s:
        front = np.array([x + L * math.cos(yaw), y + L * math.sin(yaw)])
        i = path.project(np.array([x, y]), i)
        s_now = float(path.s[i])
        if s_now > path.length - end_margin_m:
            break
        if t >= next_rec - 1e-9:
            rows.append((t, x, y, yaw, v, a, delta))
            next_rec += record_dt
        k = dt / style.noise_tau_s
        n_off += -k * n_off + style.noise_offset_m * math.sqrt(2 * k) * rng.standard_normal()
        n_v += -k * n_v + style.noise_speed_mps * math.sqrt(2 * k) * rng.standard_normal()
        # --- speed: the previewed profile (every curve ahead reachable with comfortable braking b), then IDM
        j_end = path.index(s_now + max(50.0, v * v / (2 * b) + 10.0))
        d_ahead = path.s[i:j_end] - s_now
        v_des = style.speed_factor * lane.speed_limit_mps + n_v
        if j_end > i:
            v_des = min(v_des, float(np.min(np.sqrt(curve_v[i:j_end] ** 2 + 2 * b * d_ahead))))
        for s0 in crossings:
            if s_now < s0 + 2.0:
                v_des = min(v_des, math.sqrt(style.crosswalk_speed_mps**2 + 2 * b * max(s0 - s_now, 0.0)))
        v_des = max(v_des, 0.5)
        acc = style.accel_comfort_mps2 * (1.0 - (max(v, 0.0) / v_des) ** IDM_DELTA)
        for k_s, (s_line, line) in enumerate(stops):
            gap = s_line - s_now - 1.5
            if k_s in passed or gap < -0.5:
                continue
            if not line.is_red(t):
                continue
            if gap < v * v / (2 * veh.decel_max_mps2 * 0.8) - 0.5 and v > 1.0:
                passed.add(k_s)  # too late to stop: drive on
                continue
            s_star = IDM_GAP_M + v * IDM_HEADWAY_S + v * v / (2 * math.sqrt(style.accel_comfort_mps2 * b))
            acc -= style.accel_comfort_mps2 * (s_star / max(gap + IDM_GAP_M, 0.1)) ** 2
        acc = float(np.clip(acc, -veh.decel_max_mps2 * 0.8, style.accel_comfort_mps2))
        if v <= 0.05 and acc < 0:
            acc = 0.0
        a += float(np.clip(acc - a, -veh.jerk_max_mps3 * 0.5 * dt, veh.jerk_max_mps3 * 0.5 * dt))
        # --- steering: Stanley on the front axle towards the line, with the lane's curvature as feedforward
        jf = path.project(front, i)
        kap = float(path.kappa[jf])
        off = style.lateral_offset_m + n_off + style.curve_cut_m * float(np.clip(kap / CUT_CURVATURE, -1.0, 1.0))
        target = path.p[jf] + off * path.n[jf]
        e = float(np.dot(target - front, path.n[jf]))  # > 0: the line is to the left
        head = math.atan2(path.t[jf, 1], path.t[jf, 0]) - yaw
        head = (head + math.pi) % (2 * math.pi) - math.pi
        d_des = head + math.atan2(STANLEY_GAIN * e, max(v, 0.0) + 1.0) + math.atan(L * kap)
        d_des = float(np.clip(d_des, -veh.wheel_angle_max_rad, veh.wheel_angle_max_rad))
        rate = veh.steering_rate_max_radps * 0.5 * dt
        d_new = delta + float(np.clip(d_des - delta, -rate, rate))
        v_new = max(v + a * dt, 0.0)
        if v_new == 0.0:
            a = 0.0
        x, y, yaw = bicycle_step(x, y, yaw, 0.5 * (v + v_new), 0.5 * (delta + d_new), L, dt)
        v, delta = v_new, d_new
        t += dt
    return as_demonstration(rows, demo_id, style)
