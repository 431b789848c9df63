"""Scenarios: lanes, road edges, conflict areas, stop lines, obstacles, other vehicles and demonstrations, in a
JSON format documented in docs/formats.md. :func:`read_scenario` validates everything a user may write by hand."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from drive_irl.errors import InputError
from drive_irl.names import check_name
from drive_irl.numbers import COORD_MAX_M, check_size, loads_json

from .odometry import Odometry, read_odometry_csv

FORMAT = "drive-irl-scenario"
VERSION = 1


@dataclass(frozen=True)
class Lane:
    id: str
    centerline: np.ndarray
    """(n, 2) float64 [m], ordered in the driving direction"""
    width_m: np.ndarray
    """(n,) float64 [m] lane width at each centerline point"""
    speed_limit_mps: float
    cost: float = 0.0
    """lane cost potential: 0 preferred lane, higher for others, 1 against traffic"""
    left_neighbor: str | None = None
    right_neighbor: str | None = None


@dataclass(frozen=True)
class ConflictArea:
    id: str
    polygon: np.ndarray
    """(n, 2) [m]"""
    kind: str = "crosswalk"


@dataclass(frozen=True)
class StopLine:
    id: str
    points: np.ndarray
    """(2, 2) [m] the two ends of the line"""
    red: tuple[tuple[float, float], ...] = ()
    """[s] time windows during which the line must not be crossed; empty = always red"""
    approach_yaw: float = 0.0
    """[rad] direction from which traffic approaches (set from the nearest lane on load)"""

    def is_red(self, t: float) -> bool:
        if not self.red:
            return True
        return any(a <= t <= b for a, b in self.red)


@dataclass(frozen=True)
class Obstacle:
    id: str
    polygon: np.ndarray


@dataclass(frozen=True)
class Vehicle:
    """Another road user: its size and its recorded (or scripted) track."""

    id: str
    length_m: float
    width_m: float
    track: Odometry
    """t, x, y (centre of the box), yaw, v"""


@dataclass(frozen=True)
class Demonstration:
    id: str
    odometry: Odometry
    driver: str = ""


@dataclass(frozen=True)
class Scenario:
    id: str
    lanes: tuple[Lane, ...]
    road_edges: tuple[np.ndarray, ...] = ()
    conflict_areas: tuple[ConflictArea, ...] = ()
    stop_lines: tuple[StopLine, ...] = ()
    obstacles: tuple[Obstacle, ...] = ()
    demonstrations: tuple[Demonstration, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)
    vehicles: tuple[Vehicle, ...] = ()
    """other road users; one whose id is a demonstration's id is that demonstration's own car (left out of its
    cycles)"""

    def demo(self, demo_id: str) -> Demonstration:
        for d in self.demonstrations:
            if d.id == demo_id:
                return d
        known = ", ".join(d.id for d in self.demonstrations) or "none"
        raise InputError(f"no demonstration {demo_id!r} in scenario {self.id!r}; known: {known}")

    def shifted(self, dx: float, dy: float) -> Scenario:
        """The same scenario moved by (dx, dy) [m]: every lane, edge, area, line, obstacle and demonstration."""
        d = np.array([dx, dy], dtype=np.float64)
        mv = lambda a: np.asarray(a, dtype=np.float64) + d  # noqa: E731

        def odo(o: Odometry) -> Odometry:
            return replace(o, x=o.x + dx, y=o.y + dy)

        return replace(
            self,
            lanes=tuple(replace(ln, centerline=mv(ln.centerline)) for ln in self.lanes),
            road_edges=tuple(mv(e) for e in self.road_edges),
            conflict_areas=tuple(replace(c, polygon=mv(c.polygon)) for c in self.conflict_areas),
            stop_lines=tuple(replace(sl, points=mv(sl.points)) for sl in self.stop_lines),
            obstacles=tuple(replace(ob, polygon=mv(ob.polygon)) for ob in self.obstacles),
            demonstrations=tuple(replace(dm, odometry=odo(dm.odometry)) for dm in self.demonstrations),
            vehicles=tuple(replace(vh, track=odo(vh.track)) for vh in self.vehicles),
        )

    def bounds(self, margin: float = 0.0) -> tuple[float, float, float, float]:
        pts = [ln.centerline for ln in self.lanes] + list(self.road_edges)
        allp = np.concatenate(pts, axis=0)
        wmax = max(float(ln.width_m.max()) for ln in self.lanes)
        m = margin + wmax
        return (
            float(allp[:, 0].min() - m),
            float(allp[:, 1].min() - m),
            float(allp[:, 0].max() + m),
            float(allp[:, 1].max() + m),
        )


# ----------------------------------------------------------------------------------------------- reading
def _points(value: Any, src: object, key: str, min_len: int = 2) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("expected a list of [x, y] points", src, key) from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InputError(f"expected a list of [x, y] points, got shape {arr.shape}", src, key)
    if len(arr) < min_len:
        raise InputError(f"needs at least {min_len} points, got {len(arr)}", src, key)
    if not np.all(np.isfinite(arr)):
        raise InputError("NaN or infinite coordinate", src, key)
    if np.abs(arr).max() > COORD_MAX_M:
        raise InputError(f"a coordinate beyond {COORD_MAX_M:g} m", src, key)
    return arr


def _num(
    d: dict, name: str, src: object, key: str, default: Any = None, lo: float | None = None, hi: float | None = None
) -> float:
    if name not in d:
        if default is None:
            raise InputError(f"missing {name!r}", src, key)
        return default
    v = d[name]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise InputError(f"expected a finite number, got {v!r}", src, f"{key}.{name}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise InputError(f"{v} out of range [{lo}, {hi}]", src, f"{key}.{name}")
    return float(v)


def _check_keys(d: Any, allowed: set[str], src: object, key: str) -> dict:
    if not isinstance(d, dict):
        raise InputError("expected an object", src, key)
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise InputError(f"unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}", src, key)
    return d


def _lane(d: Any, src: object, key: str) -> Lane:
    _check_keys(
        d,
        {
            "id",
            "centerline",
            "width_m",
            "left",
            "right",
            "speed_limit_mps",
            "cost",
            "direction",
            "left_neighbor",
            "right_neighbor",
        },
        src,
        key,
    )
    lid = _id(d, src, key, key)
    if "centerline" in d:
        c = _points(d["centerline"], src, f"{key}.centerline")
        w = d.get("width_m", 3.5)
        if isinstance(w, list):
            try:
                w = np.asarray(w, dtype=np.float64)
            except (TypeError, ValueError):
                raise InputError("expected a number or a list of numbers", src, f"{key}.width_m") from None
            if w.shape != (len(c),):
                raise InputError(f"needs {len(c)} widths (one per point), got {w.shape}", src, f"{key}.width_m")
        else:
            w = np.full(len(c), _num(d, "width_m", src, key, 3.5, 0.5, 50.0))
        if not np.all(np.isfinite(w)) or np.any(w < 0.5):
            raise InputError("widths must be finite and >= 0.5 m", src, f"{key}.width_m")
    elif "left" in d and "right" in d:
        left = _points(d["left"], src, f"{key}.left")
        right = _points(d["right"], src, f"{key}.right")
        if len(left) != len(right):
            left, right = _resample_pair(left, right)
        c = 0.5 * (left + right)
        w = np.linalg.norm(left - right, axis=1)
        if np.any(w < 0.5):
            raise InputError("left and right boundaries are closer than 0.5 m", src, key)
    else:
        raise InputError("a lane needs a 'centerline' (with 'width_m') or 'left' and 'right' boundaries", src, key)
    direction = d.get("direction", "forward")
    if direction not in ("forward", "backward"):
        raise InputError(f"direction must be 'forward' or 'backward', got {direction!r}", src, f"{key}.direction")
    if direction == "backward":
        c, w = c[::-1].copy(), w[::-1].copy()
    seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
    if np.any(seg < 1e-6):
        keep = np.concatenate([[True], seg >= 1e-6])
        c, w = c[keep], w[keep]
        if len(c) < 2:
            raise InputError("centerline has fewer than 2 distinct points", src, key)
    return Lane(
        id=lid,
        centerline=c,
        width_m=w,
        speed_limit_mps=_num(d, "speed_limit_mps", src, key, 13.9, 0.1, 100.0),
        cost=_num(d, "cost", src, key, 0.0, 0.0, 1.0),
        left_neighbor=_opt_str(d, "left_neighbor", src, key),
        right_neighbor=_opt_str(d, "right_neighbor", src, key),
    )


def _opt_str(d: dict, name: str, src: object, key: str) -> str | None:
    v = d.get(name)
    if v is not None and not isinstance(v, str):
        raise InputError(f"expected a string, got {type(v).__name__} {v!r}", src, f"{key}.{name}")
    return v


def _id(d: dict, src: object, key: str, default: str) -> str:
    v = d.get("id", default)
    if isinstance(v, bool) or not isinstance(v, str | int):
        raise InputError(f"expected a string, got {type(v).__name__} {v!r}", src, f"{key}.id")
    return str(v)


def _resample_pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = max(len(a), len(b))
    return resample_polyline(a, n), resample_polyline(b, n)


def resample_polyline(p: np.ndarray, n: int) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    q = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(q, s, p[:, 0]), np.interp(q, s, p[:, 1])], axis=1)


def _demo(d: Any, src: object, key: str, base: Path | None) -> Demonstration:
    _check_keys(d, {"id", "driver", "odometry", "odometry_csv"}, src, key)
    did = _id(d, src, key, key)
    return Demonstration(did, _track(d, src, key, base, "odometry"), _opt_str(d, "driver", src, key) or "")


def _track(d: dict, src: object, key: str, base: Path | None, name: str) -> Odometry:
    """A timed track from ``name`` (columns) or ``name``_csv (a path, relative to the scenario file)."""
    if name in d:
        cols = d[name]
        if not isinstance(cols, dict):
            raise InputError(f"{name} must be an object of columns {{t: [...], x: [...], ...}}", src, key)
        return Odometry.from_columns(cols, f"{src}: {key}.{name}")
    if f"{name}_csv" in d:
        if not isinstance(d[f"{name}_csv"], str):
            raise InputError("expected a path (string)", src, f"{key}.{name}_csv")
        p = Path(d[f"{name}_csv"])
        if not p.is_absolute() and base is not None:
            p = base / p
        return read_odometry_csv(p)
    raise InputError(f"needs {name!r} columns or a {name + '_csv'!r} path", src, key)


def _vehicle(d: Any, src: object, key: str, base: Path | None) -> Vehicle:
    _check_keys(d, {"id", "length_m", "width_m", "track", "track_csv"}, src, key)
    if "id" not in d:
        raise InputError("missing 'id'", src, key)
    vid = _id(d, src, key, key)
    length = _num(d, "length_m", src, f"{key} ({vid})", None, 0.3, 30.0)
    width = _num(d, "width_m", src, f"{key} ({vid})", None, 0.3, 5.0)
    return Vehicle(vid, length, width, _track(d, src, f"{key} ({vid})", base, "track"))


SCENARIO_KEYS = (
    "lanes",
    "road_edges",
    "conflict_areas",
    "stop_lines",
    "obstacles",
    "demonstrations",
    "vehicles",
    "id",
    "version",
    "format",
    "meta",
)
"""the top-level keys a scenario file may have"""


def scenario_from_dict(data: Any, src: object = "<scenario>", base: Path | None = None) -> Scenario:
    _check_keys(data, set(SCENARIO_KEYS), src, "scenario")
    if data.get("format", FORMAT) != FORMAT:
        raise InputError(f"format is {data.get('format')!r}, expected {FORMAT!r}", src, "format")
    if data.get("version", VERSION) != VERSION:
        raise InputError(
            f"version {data.get('version')!r} is not supported; this tool reads version {VERSION}", src, "version"
        )
    lanes_raw = data.get("lanes")
    if not isinstance(lanes_raw, list) or not lanes_raw:
        raise InputError("a scenario needs at least one lane", src, "lanes")
    lanes = tuple(_lane(d, src, f"lanes[{i}]") for i, d in enumerate(lanes_raw))
    ids = [ln.id for ln in lanes]
    if len(set(ids)) != len(ids):
        raise InputError("lane ids must be unique", src, "lanes")
    for ln in lanes:
        for nb in (ln.left_neighbor, ln.right_neighbor):
            if nb is not None and nb not in ids:
                raise InputError(f"neighbour {nb!r} is not a lane id", src, f"lane {ln.id}")
    edges = tuple(_points(e, src, f"road_edges[{i}]") for i, e in enumerate(_list(data, "road_edges", src)))
    conflicts = []
    for i, c in enumerate(_list(data, "conflict_areas", src)):
        _check_keys(c, {"id", "kind", "polygon"}, src, f"conflict_areas[{i}]")
        conflicts.append(
            ConflictArea(
                str(c.get("id", i)),
                _points(c.get("polygon"), src, f"conflict_areas[{i}].polygon", 3),
                str(c.get("kind", "crosswalk")),
            )
        )
    stops = []
    for i, s in enumerate(_list(data, "stop_lines", src)):
        k = f"stop_lines[{i}]"
        _check_keys(s, {"id", "points", "red"}, src, k)
        pts = _points(s.get("points"), src, f"{k}.points")
        if len(pts) != 2:
            raise InputError("a stop line has exactly 2 points", src, f"{k}.points")
        red = []
        windows = s.get("red", [])
        if not isinstance(windows, list):
            raise InputError("expected a list of [t_start, t_end] windows", src, f"{k}.red")
        for j, win in enumerate(windows):
            if (
                not isinstance(win, list)
                or len(win) != 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in win)
                or win[0] > win[1]
            ):
                raise InputError("each red window is [t_start, t_end] with t_start <= t_end", src, f"{k}.red[{j}]")
            red.append((float(win[0]), float(win[1])))
        stops.append(StopLine(str(s.get("id", i)), pts, tuple(red), approach_yaw(pts, lanes)))
    obstacles = []
    for i, o in enumerate(_list(data, "obstacles", src)):
        _check_keys(o, {"id", "polygon"}, src, f"obstacles[{i}]")
        obstacles.append(Obstacle(str(o.get("id", i)), _points(o.get("polygon"), src, f"obstacles[{i}].polygon", 3)))
    demos = tuple(_demo(d, src, f"demonstrations[{i}]", base) for i, d in enumerate(_list(data, "demonstrations", src)))
    dids = [d.id for d in demos]
    if len(set(dids)) != len(dids):
        raise InputError("demonstration ids must be unique", src, "demonstrations")
    vehicles = tuple(_vehicle(d, src, f"vehicles[{i}]", base) for i, d in enumerate(_list(data, "vehicles", src)))
    vids = [v.id for v in vehicles]
    if len(set(vids)) != len(vids):
        raise InputError("vehicle ids must be unique", src, "vehicles")
    meta = data.get("meta", {})
    if not isinstance(meta, dict):
        raise InputError("meta must be an object", src, "meta")
    sid = data.get("id", "scenario")
    return Scenario(
        check_name(str(sid) if isinstance(sid, int) and not isinstance(sid, bool) else sid, "scenario id", src, "id"),
        lanes,
        edges,
        tuple(conflicts),
        tuple(stops),
        tuple(obstacles),
        demos,
        meta,
        vehicles,
    )


def _list(data: dict, name: str, src: object) -> list:
    v = data.get(name, [])
    if not isinstance(v, list):
        raise InputError("expected a list", src, name)
    return v


def approach_yaw(pts: np.ndarray, lanes: tuple[Lane, ...]) -> float:
    mid = pts.mean(axis=0)
    best, yaw = math.inf, 0.0
    for ln in lanes:
        c = ln.centerline
        d = np.linalg.norm(c - mid, axis=1)
        i = int(np.argmin(d))
        if d[i] < best:
            j = min(i, len(c) - 2)
            tangent = c[j + 1] - c[j]
            best, yaw = d[i], math.atan2(tangent[1], tangent[0])
    return yaw


def read_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario JSON file; every problem is an :class:`InputError` naming the file."""
    p = Path(path)
    if not p.is_dir():
        check_size(p, "scenario")
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise InputError("file not found", p) from None
    except IsADirectoryError:
        raise InputError("is a directory, expected a scenario JSON file", p) from None
    except UnicodeDecodeError:
        raise InputError("not a text (UTF-8) JSON file", p) from None
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", p) from None
    try:
        data = loads_json(text)
    except json.JSONDecodeError as e:
        raise InputError(f"malformed JSON at line {e.lineno} column {e.colno}: {e.msg}", p) from None
    except RecursionError:
        raise InputError("malformed JSON: nested too deeply", p) from None
    return scenario_from_dict(data, p, p.parent)


# ----------------------------------------------------------------------------------------------- writing
def _r(a: np.ndarray, nd: int = 4) -> list:
    return np.round(np.asarray(a, dtype=np.float64), nd).tolist()


def scenario_to_dict(sc: Scenario) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "version": VERSION,
        "id": sc.id,
        "lanes": [
            {
                "id": ln.id,
                "centerline": _r(ln.centerline),
                "width_m": _r(ln.width_m, 3),
                "speed_limit_mps": ln.speed_limit_mps,
                "cost": ln.cost,
                "left_neighbor": ln.left_neighbor,
                "right_neighbor": ln.right_neighbor,
            }
            for ln in sc.lanes
        ],
        "road_edges": [_r(e) for e in sc.road_edges],
        "conflict_areas": [{"id": c.id, "kind": c.kind, "polygon": _r(c.polygon)} for c in sc.conflict_areas],
        "stop_lines": [{"id": s.id, "points": _r(s.points), "red": [list(w) for w in s.red]} for s in sc.stop_lines],
        "obstacles": [{"id": o.id, "polygon": _r(o.polygon)} for o in sc.obstacles],
        "demonstrations": [
            {"id": d.id, "driver": d.driver, "odometry": {k: _r(v, 5) for k, v in d.odometry.to_columns().items()}}
            for d in sc.demonstrations
        ],
        "vehicles": [
            {
                "id": v.id,
                "length_m": v.length_m,
                "width_m": v.width_m,
                "track": {k: _r(getattr(v.track, k), 4) for k in ("t", "x", "y", "yaw", "v")},
            }
            for v in sc.vehicles
        ],
        "meta": sc.meta,
    }


def scenario_digest(sc: Scenario) -> str:
    """A short SHA-256 of the scenario's content (its file form): recordings store it to refuse resuming with
    another road of the same id."""
    text = json.dumps(scenario_to_dict(sc), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def write_scenario(sc: Scenario, path: str | Path) -> None:
    """Write atomically (temporary file, then rename)."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(scenario_to_dict(sc), separators=(",", ":")))
    tmp.replace(p)
