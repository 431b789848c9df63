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
from .signals import SAME_WAY_COS as SIGNALS_SAME_WAY_COS
from .signals import SignalEvidence
from .traffic import in_corridor

TREND_S = 2.0
"""[s] how far back ``speed_trend`` looks"""
ACCEL_TREND_S = 1.0
"""[s] how far back ``acceleration_trend`` looks"""
HISTORY_S = max(TREND_S, ACCEL_TREND_S) + 0.5
"""[s] how much of the drive before a cycle's start its context reads, at most (with a margin for the rows'
spacing)"""
LEAD_TREND_S = 1.0
"""[s] how far back ``lead_trend`` looks"""
AHEAD_STEP_M = 10.0
"""[m] the step of the walk along the lanes' direction field that ``target_ahead`` and ``curve_ahead`` sample"""
SAME_WAY_COS = math.cos(math.radians(45.0))
"""a stop line counts for a car heading within 45 degrees of its approach direction"""
BESIDE_LAT_M = (2.0, 6.0)
GRID_S = 0.05
"""[s] the time grid of :class:`TrafficGrid`"""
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
        self.traffic = TrafficGrid(sc.vehicles)
        """the scenario's recorded vehicles on one time grid"""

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
        out[:, CONTEXT_INDEX["stop_distance"]] = self._stop_distances(x, y, yaw, times, own_id)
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

    def _stop_distances(self, x, y, yaw, times, own_id: str | None) -> np.ndarray:
        """Per cycle, the distance ahead [m] to the nearest stop line red at its start for the car's direction of
        travel (the scenario's, within 45 degrees of their approach, and those the other recorded cars imply, as
        world.signals.SignalEvidence.lines gives a cycle), CONTEXT_REACH_M where none is within it."""
        c, s = np.cos(yaw), np.sin(yaw)
        best = np.full(len(times), CONTEXT_REACH_M)
        for ln in self.sc.stop_lines:
            red = np.array([ln.is_red(float(t)) for t in times])
            mx, my = ln.points.mean(axis=0)
            along = (mx - x) * c + (my - y) * s
            half = 0.5 * float(np.hypot(*(ln.points[1] - ln.points[0])))
            ok = red & (np.cos(ln.approach_yaw - yaw) >= SAME_WAY_COS) & (along > 0.0)
            ok &= np.abs(-(mx - x) * s + (my - y) * c) <= half + 2.0
            best = np.where(ok, np.minimum(best, along), best)
        if self.signals is not None and len(times):
            rows = self.signals.lines(own_id, float(times.min()), float(times.max()))  # red at some start
            if len(rows):
                dx, dy = x[:, None] - rows[None, :, 0], y[:, None] - rows[None, :, 1]
                red = (rows[None, :, 5] <= times[:, None]) & (times[:, None] <= rows[None, :, 6])
                same_way = rows[None, :, 2] * c[:, None] + rows[None, :, 3] * s[:, None] > SIGNALS_SAME_WAY_COS
                ahead = dx * rows[None, :, 2] + dy * rows[None, :, 3] < 0.0
                ok = red & same_way & ahead & (np.hypot(dx, dy) <= CONTEXT_REACH_M)
                along = np.where(ok, -(dx * rows[None, :, 2] + dy * rows[None, :, 3]), np.inf)
                best = np.minimum(best, along.min(axis=1))
        return np.maximum(best, 0.0)

    def _cars(self, x, y, yaw, v, times, own_id: str | None, vehicles):
        """Per cycle: (lead gap [m], closing speed [m/s], the lead's speed trend [m/s], smallest gap beside [m]);
        the other cars where world.traffic.predict's log replay puts them at each cycle's start (and, for the
        trend, 1 s before), every car at once (:class:`TrafficGrid`)."""
        cfg = self.cfg
        grid = self.traffic if vehicles is self.sc.vehicles else TrafficGrid(vehicles)
        n = len(times)
        if grid.n == 0:
            return np.full(n, CONTEXT_REACH_M), np.zeros(n), np.zeros(n), np.full(n, CONTEXT_BESIDE_M)
        qx, qy, _, qv, present = grid.at(times)
        present &= (grid.ids != own_id)[:, None]
        c, s = np.cos(yaw)[None], np.sin(yaw)[None]
        rx, ry = qx - x[None], qy - y[None]
        along, lat = rx * c + ry * s, -rx * s + ry * c
        bumper = np.maximum(np.abs(along) - 0.5 * cfg.vehicle.length_m - 0.5 * grid.lengths[:, None], 0.0)
        ahead = present & (along > 0) & in_corridor(lat, 0.5 * grid.widths[:, None], cfg)
        cand = np.where(ahead, bumper, np.inf)
        lead = np.argmin(cand, axis=0)
        cols = np.arange(n)
        has = cand[lead, cols] < CONTEXT_REACH_M
        gap = np.where(has, cand[lead, cols], CONTEXT_REACH_M)
        v_lead = qv[lead, cols]
        _, _, _, bv, b_present = grid.at(times - LEAD_TREND_S)
        trend = np.where(b_present[lead, cols], v_lead - bv[lead, cols], 0.0)
        side = present & ~ahead & (np.abs(lat) >= BESIDE_LAT_M[0]) & (np.abs(lat) <= BESIDE_LAT_M[1])
        beside = np.minimum(np.where(side, bumper, np.inf).min(axis=0), CONTEXT_BESIDE_M)
        return gap, np.where(has, v - v_lead, 0.0), np.where(has, trend, 0.0), beside


class TrafficGrid:
    """Other vehicles' recorded tracks on one time grid, so that every car's pose at many times is one array
    operation: world.traffic.predict's log replay (the recorded track, at constant velocity beyond its end,
    absent before its start), its linear interpolation taken on a grid of GRID_S (exact where a track's samples lie
    on the grid, as NGSIM's 0.1 s samples do, or the track is linear between them)."""

    def __init__(self, vehicles):
        vehicles = tuple(vehicles)
        self.n = len(vehicles)
        self.ids = np.array([vh.id for vh in vehicles], dtype=object)
        self.lengths = np.array([vh.length_m for vh in vehicles], dtype=np.float64)
        self.widths = np.array([vh.width_m for vh in vehicles], dtype=np.float64)
        if not self.n:
            return
        self.t0 = np.array([vh.track.t[0] for vh in vehicles], dtype=np.float64)
        self.t1 = np.array([vh.track.t[-1] for vh in vehicles], dtype=np.float64)
        self.g0 = float(np.floor(self.t0.min() / GRID_S) * GRID_S)
        g = self.g0 + GRID_S * np.arange(int(np.ceil((self.t1.max() - self.g0) / GRID_S)) + 2)
        self.cols = {k: np.stack([np.interp(g, vh.track.t, getattr(vh.track, k)) for vh in vehicles])
                     for k in ("x", "y", "yaw", "v")}  # fmt: skip

    def at(self, times: np.ndarray):
        """(V, n) x, y, yaw, v and presence (bool) of every vehicle at ``times``."""
        base = np.clip(np.asarray(times, dtype=np.float64)[None], self.t0[:, None], self.t1[:, None])
        f = (base - self.g0) / GRID_S
        i0 = np.clip(np.floor(f).astype(np.int64), 0, self.cols["x"].shape[1] - 2)
        w = f - i0
        rows = np.arange(self.n)[:, None]
        st = {k: a[rows, i0] * (1.0 - w) + a[rows, i0 + 1] * w for k, a in self.cols.items()}
        on = np.maximum(np.asarray(times, dtype=np.float64)[None] - base, 0.0)
        x = st["x"] + st["v"] * np.cos(st["yaw"]) * on
        y = st["y"] + st["v"] * np.sin(st["yaw"]) * on
        return x, y, st["yaw"], st["v"], np.asarray(times, dtype=np.float64)[None] >= self.t0[:, None]


DRIVE_KEYS = ("t", "x", "y", "yaw", "v", "a")
"""the arrays of a drive a context reads"""
