"""A cycle's context: what the car knows at the cycle's start, the input of a situational reward model
(drive_irl.layout.CONTEXTS names and documents each entry; rewards/situational.py maps it to the cycle's weights).

Every entry is computed from the car's own drive up to the cycle's start (never after it), the map, the stop lines
red at that moment and the other cars' poses at that moment and one second before: the same function serves
recorded drives (the human's odometry up to t) and closed-loop drives (the states the planner drove)."""

from __future__ import annotations

import math

import numpy as np

from drive_irl.config import Config
from drive_irl.layout import (
    CH_COS,
    CH_CURVE,
    CH_DRIVABLE,
    CH_LANE_OFFSET,
    CH_SIN,
    CH_SPEED_LIMIT,
    CH_TARGET_SPEED,
    CONTEXT_AHEAD_M,
    CONTEXT_BESIDE_M,
    CONTEXT_INDEX,
    CONTEXT_REACH_M,
    X,
)

from .maps import RoadMap
from .scenario import Scenario
from .signals import SignalEvidence
from .traffic import in_corridor, predict

TREND_S = 2.0
"""[s] how far back ``speed_trend`` looks"""
ACCEL_TREND_S = 1.0
"""[s] how far back ``acceleration_trend`` looks"""
LEAD_TREND_S = 1.0
"""[s] how far back ``lead_trend`` looks"""
AHEAD_STEP_M = 10.0
"""[m] the step of the walk along the lanes' direction field that ``target_ahead`` and ``curve_ahead`` sample"""
SAME_WAY_COS = math.cos(math.radians(45.0))
"""a stop line counts for a car heading within 45 degrees of its approach direction"""
BESIDE_LAT_M = (2.0, 6.0)
"""[m] how far across a car's centre lies from the ego's axis to count as beside it"""


class ContextBuilder:
    """Contexts of cycles on one scenario: its map, stop lines and vehicles (built once, read only)."""

    def __init__(self, sc: Scenario, cfg: Config, road: RoadMap | None = None, signals: SignalEvidence | None = None):
        self.sc, self.cfg = sc, cfg
        self.road = road if road is not None else RoadMap(sc, cfg.features)
        tc = cfg.traffic
        if signals is None and tc.infer_stop_lines and tc.max_stop_lines > 0 and sc.vehicles:
            signals = SignalEvidence(sc.vehicles, tc)
        self.signals = signals

    def context(self, own: dict[str, np.ndarray], t: float, own_id: str | None = None) -> np.ndarray:
        """(X,) float32 raw context (units of drive_irl.layout.CONTEXTS) of a cycle starting at t.

        ``own``: the car's drive up to t, arrays ``t``, ``x``, ``y``, ``yaw``, ``v``, ``a`` (only rows at times
        <= t are read, the state at t interpolated); ``own_id``: the car's id among the scenario's vehicles (left
        out)."""
        keep = np.asarray(own["t"]) <= t + 1e-9
        if not np.any(keep):
            raise ValueError("the car's drive holds no state at or before the cycle's start")
        return self.contexts({k: np.asarray(own[k], dtype=np.float64)[keep] for k in DRIVE_KEYS}, [t], own_id)[0]

    def contexts(self, drive, times, own_id: str | None = None, vehicles=None) -> np.ndarray:
        """(n, X) float32 contexts of cycles starting at ``times`` along one drive (an Odometry or a dict of the
        arrays of DRIVE_KEYS): each row reads the drive at its own start time and earlier only. ``vehicles``: the
        other road users as they drove (closed loop among reactive agents), else the scenario's recordings."""
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        n = len(times)
        dt = np.asarray(drive["t"] if isinstance(drive, dict) else drive.t, dtype=np.float64)

        def col(k: str) -> np.ndarray:
            return np.asarray(drive[k] if isinstance(drive, dict) else getattr(drive, k), dtype=np.float64)

        if n and (times.max() > dt[-1] + 1e-9 or times.min() < dt[0] - 1e-9):
            raise ValueError("a cycle starts outside the drive")
        x, y, yaw, v, a = (np.interp(times, dt, col(k)) for k in ("x", "y", "yaw", "v", "a"))
        out = np.zeros((n, X), dtype=np.float64)
        if n == 0:
            return out.astype(np.float32)
        out[:, CONTEXT_INDEX["speed"]] = v
        out[:, CONTEXT_INDEX["acceleration"]] = a
        out[:, CONTEXT_INDEX["speed_trend"]] = v - np.interp(np.maximum(times - TREND_S, dt[0]), dt, col("v"))
        out[:, CONTEXT_INDEX["acceleration_trend"]] = a - np.interp(
            np.maximum(times - ACCEL_TREND_S, dt[0]), dt, col("a")
        )
        here = self.road.sample(x, y)
        lane_yaw = np.arctan2(here[:, CH_SIN], here[:, CH_COS])
        out[:, CONTEXT_INDEX["lateral_speed"]] = v * np.sin(yaw - lane_yaw)
        out[:, CONTEXT_INDEX["speed_limit"]] = here[:, CH_SPEED_LIMIT]
        out[:, CONTEXT_INDEX["lane_offset"]] = here[:, CH_LANE_OFFSET]
        target, curve = self._road_ahead(x, y, yaw, here)
        out[:, CONTEXT_INDEX["target_ahead"]] = target
        out[:, CONTEXT_INDEX["curve_ahead"]] = curve
        out[:, CONTEXT_INDEX["stop_distance"]] = [
            self._stop_distance(x[i], y[i], yaw[i], times[i], own_id) for i in range(n)
        ]
        cars = self._cars(x, y, yaw, v, times, own_id, self.sc.vehicles if vehicles is None else vehicles)
        for name, val in zip(("lead_gap", "lead_closing", "lead_trend", "beside_gap"), cars, strict=True):
            out[:, CONTEXT_INDEX[name]] = val
        return out.astype(np.float32)

    def _road_ahead(self, x, y, yaw, here: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The lowest target speed and the largest |curve| over CONTEXT_AHEAD_M of road ahead: a walk along the
        map's lane direction (followed the way within 90 degrees of the car's heading) from the car's position,
        stopped where it leaves the drivable road."""
        target, curve = here[:, CH_TARGET_SPEED].astype(np.float64), np.abs(here[:, CH_CURVE]).astype(np.float64)
        px, py, hx, hy = x.copy(), y.copy(), np.cos(yaw), np.sin(yaw)
        on = here[:, CH_DRIVABLE] > 0.5
        tex = here
        for _ in range(int(CONTEXT_AHEAD_M / AHEAD_STEP_M)):
            dx, dy = tex[:, CH_COS].astype(np.float64), tex[:, CH_SIN].astype(np.float64)
            flip = np.where(dx * hx + dy * hy < 0.0, -1.0, 1.0)
            norm = np.hypot(dx, dy)
            on &= norm > 1e-6
            hx = np.where(on, flip * dx / np.maximum(norm, 1e-6), hx)
            hy = np.where(on, flip * dy / np.maximum(norm, 1e-6), hy)
            px, py = np.where(on, px + AHEAD_STEP_M * hx, px), np.where(on, py + AHEAD_STEP_M * hy, py)
            on &= np.array([self.road.contains(a, b) for a, b in zip(px, py, strict=True)])
            if not on.any():
                break
            tex = self.road.sample(px, py)
            on &= tex[:, CH_DRIVABLE] > 0.5
            target = np.where(on, np.minimum(target, tex[:, CH_TARGET_SPEED]), target)
            curve = np.where(on, np.maximum(curve, np.abs(tex[:, CH_CURVE])), curve)
        return target, curve

    def _stop_distance(self, x: float, y: float, yaw: float, t: float, own_id: str | None) -> float:
        """Distance ahead [m] to the nearest stop line red at t for the car's direction of travel (the scenario's
        and those the other recorded cars imply), CONTEXT_REACH_M where none is within it."""
        c, s = math.cos(yaw), math.sin(yaw)
        best = CONTEXT_REACH_M
        for ln in self.sc.stop_lines:
            if not ln.is_red(t) or math.cos(ln.approach_yaw - yaw) < SAME_WAY_COS:
                continue
            mx, my = ln.points.mean(axis=0)
            along = (mx - x) * c + (my - y) * s
            half = 0.5 * float(np.hypot(*(ln.points[1] - ln.points[0])))
            if 0.0 < along and abs(-(mx - x) * s + (my - y) * c) <= half + 2.0:
                best = min(best, along)
        if self.signals is not None:
            rows = self.signals.lines(own_id, t, t, (x, y, yaw), CONTEXT_REACH_M)
            if len(rows):
                along = (rows[:, 0] - x) * rows[:, 2] + (rows[:, 1] - y) * rows[:, 3]
                best = min(best, float(along.min()))
        return float(max(best, 0.0))

    def _cars(self, x, y, yaw, v, times, own_id: str | None, vehicles):
        """Per cycle: (lead gap [m], closing speed [m/s], the lead's speed trend [m/s], smallest gap beside [m]);
        the other cars where world.traffic.poses_at puts them at each cycle's start (and, for the trend, 1 s
        before)."""
        cfg = self.cfg
        n = len(times)
        c, s = np.cos(yaw), np.sin(yaw)
        gap = np.full(n, CONTEXT_REACH_M)
        closing, trend = np.zeros(n), np.zeros(n)
        beside = np.full(n, CONTEXT_BESIDE_M)
        for veh in vehicles:
            if veh.id == own_id or times.max() < veh.track.t[0]:
                continue
            q = predict(veh, times, 0.0, "log")
            present = q[:, 4] > 0
            rx, ry = q[:, 0] - x, q[:, 1] - y
            along, lat = rx * c + ry * s, -rx * s + ry * c
            bumper = np.maximum(np.abs(along) - 0.5 * cfg.vehicle.length_m - 0.5 * veh.length_m, 0.0)
            ahead = present & (along > 0) & in_corridor(lat, 0.5 * veh.width_m, cfg)
            new = ahead & (bumper < gap)
            if new.any():
                before = predict(veh, times - LEAD_TREND_S, 0.0, "log")
                gap = np.where(new, bumper, gap)
                closing = np.where(new, v - q[:, 3], closing)
                trend = np.where(new, np.where(before[:, 4] > 0, q[:, 3] - before[:, 3], 0.0), trend)
            side = present & ~ahead & (np.abs(lat) >= BESIDE_LAT_M[0]) & (np.abs(lat) <= BESIDE_LAT_M[1])
            beside = np.where(side, np.minimum(beside, bumper), beside)
        return gap, closing, trend, beside


DRIVE_KEYS = ("t", "x", "y", "yaw", "v", "a")
"""the arrays of a drive a context reads"""
