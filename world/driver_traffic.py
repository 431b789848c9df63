"""The synthetic human in traffic (the ``highway`` scenario): Intelligent Driver Model car following of the
nearest vehicle ahead in its lane, and lane changes behind slower traffic by a MOBIL-like rule (change when the
target lane lets it drive faster by ``overtake_gain_mps`` and its gaps ahead and behind are safe; back to the
preferred lane when that costs nothing), with smooth random variation of speed and line. The other vehicles are
scripted and do not react. Written for straight multi-lane roads (the lanes of ``world.generators.highway``)."""

from __future__ import annotations

import math

import numpy as np

from drive_irl.config import DriverStyle, VehicleConfig

from .driver import as_demonstration
from .scenario import Demonstration, Scenario
from .traffic import VehicleIndex, idm_acceleration

IDM_DELTA = 4.0  # the IDM's free-road exponent
LANE_CHANGE_S = 4.0  # [s] duration of a lane change
SAFE_DECEL_MPS2 = 2.0  # [m/s^2] a change may make the new follower brake at most this hard


def _idm(v: float, v_des: float, gap: float, v_lead: float, style: DriverStyle) -> float:
    a, b = style.accel_comfort_mps2, style.decel_comfort_mps2
    return idm_acceleration(v, v_des, gap, v_lead, a, b, style.time_gap_s, style.min_gap_m, IDM_DELTA)


def _nearest(others, lateral: float, s: float, length: float, behind: bool = False) -> tuple[float, float]:
    """Gap [m] and speed of the nearest vehicle ahead (or behind) of arc s in the lane at ``lateral``; ``others``:
    (along, lateral, speed, half length) in road coordinates."""
    best, vb = math.inf, 0.0
    for oa, ol, ov, ohl in others:
        if abs(ol - lateral) > 1.5:
            continue
        gap = (s - oa if behind else oa - s) - ohl - 0.5 * length
        if -length < gap < best:
            best, vb = gap, ov
    return best, vb


def drive_traffic(
    sc: Scenario,
    style: DriverStyle,
    seed: int = 0,
    demo_id: str = "human",
    vehicle: VehicleConfig | None = None,
    dt: float = 0.05,
    record_dt: float = 0.1,
    max_time_s: float = 120.0,
    end_margin_m: float = 60.0,
) -> Demonstration:
    """Drive ``sc`` among its vehicles from the start of its preferred lane to near its end."""
    veh = vehicle or VehicleConfig()
    lanes = sorted(sc.lanes, key=lambda ln: ln.cost)
    base = lanes[0].centerline
    road_yaw = math.atan2(base[-1, 1] - base[0, 1], base[-1, 0] - base[0, 0])
    c, s_ = math.cos(road_yaw), math.sin(road_yaw)
    o = base[0]
    length = float(np.hypot(*(base[-1] - base[0])))

    def lateral(ln) -> float:  # a lane's centre, beside the preferred lane's [m] (left +)
        return float(-(ln.centerline[0, 0] - o[0]) * s_ + (ln.centerline[0, 1] - o[1]) * c)

    offsets = sorted(lateral(ln) for ln in lanes)
    rng = np.random.default_rng(seed)
    v_limit = lanes[0].speed_limit_mps
    s, lane, d = 5.0, 0, 0.0
    v, a = style.speed_factor * v_limit * 0.8, 0.0
    change_from, change_t = d, -1.0  # the lateral position a change started at, and its start time
    n_off = n_v = 0.0
    rows, t, next_rec, prev = [], 0.0, 0.0, None
    # every vehicle at every step time (the times the loop below reaches, summed as it sums them), in one call:
    # the same poses as poses_at per step, bit for bit (VehicleIndex.poses_at)
    times, tq = [], t
    while tq <= max_time_s:
        times.append(tq)
        tq += dt
    poses = VehicleIndex(sc.vehicles, 0.0).poses_at(np.array(times))
    step = 0
    while t <= max_time_s and s < length - end_margin_m:
        k = dt / style.noise_tau_s
        n_off += -k * n_off + style.noise_offset_m * math.sqrt(2 * k) * rng.standard_normal()
        n_v += -k * n_v + style.noise_speed_mps * math.sqrt(2 * k) * rng.standard_normal()
        v_des = style.speed_factor * v_limit + n_v
        # the others in road coordinates (along, lateral, speed, half length)
        others = []
        for vh, qx, qy, qyaw, qv in poses[step]:
            rx, ry = qx - o[0], qy - o[1]
            others.append((rx * c + ry * s_, -rx * s_ + ry * c, qv * math.cos(qyaw - road_yaw), 0.5 * vh.length_m))

        gap, v_lead = _nearest(others, offsets[lane], s, veh.length_m)
        acc = _idm(v, v_des, gap, v_lead, style)
        if change_t < 0 or t - change_t > LANE_CHANGE_S:  # decide on a lane change
            best_lane, best_acc = lane, acc
            for cand in (lane + 1, lane - 1):
                if not 0 <= cand < len(offsets):
                    continue
                g_a, v_a = _nearest(others, offsets[cand], s, veh.length_m)
                g_b, v_b = _nearest(others, offsets[cand], s, veh.length_m, behind=True)
                if g_a < style.min_gap_m + 0.5 * v or g_b < style.min_gap_m + 0.5 * max(v_b, 0.0):
                    continue
                if math.isfinite(g_b) and _idm(v_b, v_b, g_b, v, style) < -SAFE_DECEL_MPS2:
                    continue  # the new follower would have to brake hard
                a_cand = _idm(v, v_des, g_a, v_a, style)
                gain = style.overtake_gain_mps * style.accel_comfort_mps2 / max(v_des, 1.0)
                keep_right = cand < lane and a_cand >= acc - 0.1
                if a_cand > best_acc + gain or keep_right:
                    best_lane, best_acc = cand, a_cand
            if best_lane != lane:
                change_from, change_t, lane = d, t, best_lane
                acc = best_acc
        acc = float(np.clip(acc, -veh.decel_max_mps2 * 0.9, style.accel_comfort_mps2))
        if v <= 0.05 and acc < 0:
            acc = 0.0
        a += float(np.clip(acc - a, -veh.jerk_max_mps3 * 0.5 * dt, veh.jerk_max_mps3 * 0.5 * dt))
        target = offsets[lane] + style.lateral_offset_m + n_off
        if change_t >= 0 and t - change_t < LANE_CHANGE_S:
            u = (t - change_t) / LANE_CHANGE_S
            d = change_from + (target - change_from) * (u * u * (3 - 2 * u))
        else:
            d += (target - d) * min(1.0, dt / 1.5)
        v_new = max(v + a * dt, 0.0)
        if v_new == 0.0:
            a = 0.0
        s += 0.5 * (v + v_new) * dt
        v = v_new
        x, y = o[0] + s * c - d * s_, o[1] + s * s_ + d * c
        if prev is not None:
            dx, dy = x - prev[0], y - prev[1]
            yaw = math.atan2(dy, dx) if math.hypot(dx, dy) > 1e-4 else prev[2]
        else:
            yaw = road_yaw
        if t >= next_rec - 1e-9:
            rows.append((t, x, y, yaw, v, a, 0.0))
            next_rec += record_dt
        prev = (x, y, yaw)
        t += dt
        step += 1
    arr = np.asarray(rows)
    yaw_rate = np.gradient(np.unwrap(arr[:, 3]), arr[:, 0])
    arr[:, 6] = np.arctan(veh.wheelbase_m * yaw_rate / np.maximum(arr[:, 4], 1.0))  # the wheel angle it took
    return as_demonstration([tuple(r) for r in arr], demo_id, style)
