"""Stop lines inferred from the recorded traffic: where a recorded car stops with nothing ahead of it in its lane
(the head of a queue at a signal the scenario does not hold), the line just ahead of its front bumper is red from
a little before it stopped until it drives off, across the lanes beside it up to the first place another car
crossed the line meanwhile.

Log replay already plays every other car's recorded future; these lines are inferred from the same tracks and
never from the car a cycle plans for: :meth:`SignalEvidence.lines` leaves out that car's stops, and its crossings
do not shorten the other cars' lines. NGSIM's CommonRoad scenarios carry no traffic lights, while on its arterials
(Lankershim Blvd) about a tenth of the recorded time is spent stopped at the head of a queue (docs/features.md)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drive_irl.config import TrafficConfig

from .scenario import Vehicle

LANE_HALF_M = 1.6
"""[m] a car within this of the line's middle (laterally) is in the stopped car's lane"""
LINE_AHEAD_M = 0.5
"""[m] the line lies this far ahead of the stopped car's front bumper"""
AFTER_CROSSING_S = 0.5
"""[s] the line turns red no earlier than this after the last car crossed it in the stopped car's lane"""
CLEAR_M = 1.0
"""[m] a line ends this far short of where another car crossed it while red (half a car's width)"""
SAME_WAY_COS = float(np.cos(np.radians(45.0)))
"""a car within 45 degrees of the line's direction of travel goes the same way"""


@dataclass(frozen=True)
class HeadStop:
    """One recorded car stopped at the head of its lane's queue: the line ahead of its bumper and when."""

    source: str
    """the vehicle whose stop it is"""
    x: float
    y: float
    """[m] the middle of the line (ahead of the stopped car's front bumper)"""
    cos: float
    sin: float
    """the direction of travel towards the line"""
    t_stop: float
    t_go: float
    """[s] when it stopped, and when it drove off (the end of its track if it never did)"""
    crossings: tuple
    """(vehicle id, scenario time [s], lateral offset [m], left +) of every other car's front crossing the line's
    extension in the same direction, from ``lookback_s`` before the stop until the car drove off"""


class SignalEvidence:
    """The head stops of a scenario's recorded vehicles (computed once), and from them the inferred stop lines of
    a cycle for any one of the cars (:meth:`lines`)."""

    def __init__(self, vehicles: tuple[Vehicle, ...] | list[Vehicle], cfg: TrafficConfig):
        self.cfg = cfg
        self.stops: list[HeadStop] = []
        if not vehicles:
            return
        tracks = [_track(v) for v in vehicles]
        for v, tr in zip(vehicles, tracks, strict=True):
            for i0, i1 in _stopped_runs(tr["t"], tr["v"], cfg.stop_speed_mps, cfg.stop_min_s):
                t_stop, t_go = float(tr["t"][i0]), float(tr["t"][i1])
                half = 0.5 * v.length_m
                c, s = np.cos(tr["yaw"][i0]), np.sin(tr["yaw"][i0])
                fx, fy = tr["x"][i0] + half * c, tr["y"][i0] + half * s
                if any(
                    o.id != v.id and _is_ahead(ot, o.length_m, t_stop, fx, fy, c, s, cfg)
                    for o, ot in zip(vehicles, tracks, strict=True)
                ):
                    continue  # a car ahead explains the stop (even the car a cycle plans for: no line is made)
                # the line: ahead of where it stood last (a queue's head creeps up to it), facing as it stood
                c, s = np.cos(tr["yaw"][i1]), np.sin(tr["yaw"][i1])
                fx, fy = tr["x"][i1] + half * c, tr["y"][i1] + half * s
                lx, ly = fx + LINE_AHEAD_M * c, fy + LINE_AHEAD_M * s
                crossings = tuple(
                    (o.id, t, lat)
                    for o, ot in zip(vehicles, tracks, strict=True)
                    if o.id != v.id
                    for t, lat in _crossings(ot, o.length_m, lx, ly, c, s, t_stop - cfg.stop_lookback_s, t_go, cfg)
                )
                self.stops.append(HeadStop(v.id, float(lx), float(ly), float(c), float(s), t_stop, t_go, crossings))

    def lines(
        self,
        exclude: str | None,
        t0: float,
        t1: float,
        at: tuple[float, float, float] | None = None,
        reach: float = np.inf,
        limit: int | None = None,
    ) -> np.ndarray:
        """(n, 7) float64 rows (x, y, cos, sin, half length, red start, red end) of the lines red at some time in
        [t0, t1], inferred without the car ``exclude``: its own stops are left out and its crossings neither
        start a line's red later nor shorten it. (A stop behind it makes no line either: that stop is explained
        by a car, whichever.) With ``at`` (x, y, yaw of a pose): only lines for its direction of travel
        (within 45 degrees) still ahead of it within ``reach``, the nearest ``limit``, nearest first."""
        cfg = self.cfg
        lane = LANE_HALF_M
        rows = []
        for h in self.stops:
            if h.source == exclude:
                continue
            others = [(t, lat) for vid, t, lat in h.crossings if vid != exclude]
            before = [t for t, lat in others if t < h.t_stop and abs(lat) < lane]
            red_start = max([h.t_stop - cfg.stop_lookback_s] + [t + AFTER_CROSSING_S for t in before])
            if red_start > t1 or h.t_go < t0:
                continue
            during = [lat for t, lat in others if red_start <= t <= h.t_go]
            hi = min([cfg.stop_span_m] + [lat - CLEAR_M for lat in during if lat >= lane])
            lo = max([-cfg.stop_span_m] + [lat + CLEAR_M for lat in during if lat <= -lane])
            hi, lo = max(hi, lane), min(lo, -lane)
            mid = 0.5 * (hi + lo)
            x, y = h.x - mid * h.sin, h.y + mid * h.cos
            rows.append((x, y, h.cos, h.sin, 0.5 * (hi - lo), red_start, h.t_go))
        out = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
        if at is not None and len(out):
            dx, dy = at[0] - out[:, 0], at[1] - out[:, 1]
            dist = np.hypot(dx, dy)
            same_way = out[:, 2] * np.cos(at[2]) + out[:, 3] * np.sin(at[2]) > SAME_WAY_COS
            keep = np.flatnonzero((dx * out[:, 2] + dy * out[:, 3] < 0.0) & (dist <= reach) & same_way)
            out = out[keep[np.argsort(dist[keep], kind="stable")]]
        return out if limit is None else out[:limit]


def _track(v: Vehicle) -> dict[str, np.ndarray]:
    tr = v.track
    return {k: np.asarray(getattr(tr, k), dtype=np.float64) for k in ("t", "x", "y", "yaw", "v")}


def _stopped_runs(t: np.ndarray, v: np.ndarray, v_stop: float, min_s: float) -> list[tuple[int, int]]:
    """(first, last) sample index of every run of speeds below v_stop lasting at least min_s."""
    slow = np.concatenate([[False], v < v_stop, [False]])
    edges = np.flatnonzero(np.diff(slow.astype(np.int8)))
    runs = []
    for a, b in zip(edges[::2], edges[1::2] - 1, strict=True):
        if t[b] - t[a] >= min_s:
            runs.append((int(a), int(b)))
    return runs


def _at(tr: dict[str, np.ndarray], t: float) -> int | None:
    """The sample of a track at time t (None outside it)."""
    if t < tr["t"][0] - 1e-6 or t > tr["t"][-1] + 1e-6:
        return None
    return int(np.clip(np.searchsorted(tr["t"], t - 1e-6), 0, len(tr["t"]) - 1))


def _is_ahead(tr, length_m: float, t: float, fx: float, fy: float, c: float, s: float, cfg: TrafficConfig) -> bool:
    """Is this track's car ahead of the bumper (fx, fy) in its lane at t, going the same way, within the clear
    distance?"""
    i = _at(tr, t)
    if i is None:
        return False
    dx, dy = tr["x"][i] - fx, tr["y"][i] - fy
    lon, lat = c * dx + s * dy, -s * dx + c * dy
    same_way = np.cos(tr["yaw"][i]) * c + np.sin(tr["yaw"][i]) * s > SAME_WAY_COS
    return bool(same_way and abs(lat) < LANE_HALF_M and -0.5 * length_m < lon < cfg.stop_clear_ahead_m)


def _crossings(tr, length_m: float, lx, ly, c, s, t_a: float, t_b: float, cfg: TrafficConfig):
    """(time, lateral offset) where this track's front bumper crosses the line through (lx, ly) across the
    direction (c, s), going that way, between t_a and t_b, within the line's widest span."""
    t = tr["t"]
    k = (t >= t_a - 0.5) & (t <= t_b + 0.5)
    if k.sum() < 2:
        return []
    cy, sy = np.cos(tr["yaw"][k]), np.sin(tr["yaw"][k])
    fx, fy = tr["x"][k] + 0.5 * length_m * cy - lx, tr["y"][k] + 0.5 * length_m * sy - ly
    along, lat = c * fx + s * fy, -s * fx + c * fy
    same_way = cy * c + sy * s > SAME_WAY_COS
    hit = np.flatnonzero((along[:-1] < 0.0) & (along[1:] >= 0.0) & same_way[1:])
    tk = t[k]
    out = []
    for j in hit:
        if t_a <= tk[j + 1] <= t_b and abs(lat[j + 1]) < cfg.stop_span_m + CLEAR_M:
            out.append((float(tk[j + 1]), float(lat[j + 1])))
    return out
