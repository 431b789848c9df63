"""CommonRoad XML import (optional extra ``commonroad``): lanelets become lanes and road edges, every recorded
road user becomes a moving vehicle of the scenario (its real length and width, its smoothed track), and each car
with a long enough track also a demonstration (of the same id: its own car is left out of its cycles); static
obstacles (and road users without a track) become obstacles, traffic lights stop lines red while they are.
NGSIM jitter is smoothed before derivatives."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import re
from pathlib import Path

import numpy as np
from scipy.signal import savgol_filter

from drive_irl.errors import InputError
from drive_irl.names import safe_name
from drive_irl.numbers import COORD_MAX_M, check_size

from .odometry import WHEELBASE_M, Odometry
from .scenario import (
    Demonstration,
    Lane,
    Obstacle,
    Scenario,
    StopLine,
    Vehicle,
    approach_yaw,
    scenario_from_dict,
    scenario_to_dict,
)


def _smooth(z: np.ndarray, window: int) -> np.ndarray:
    w = min(window, len(z) - (1 - len(z) % 2))
    if w < 5:
        return z
    return savgol_filter(z, w, 2, mode="interp")


def track_to_odometry(
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    yaw: np.ndarray,
    v: np.ndarray,
    dt: float,
    source: str,
    wheelbase_m: float = WHEELBASE_M,
    smooth_s: float = 1.5,
) -> Odometry:
    """Smooth a recorded track (positions, speed) and derive heading, acceleration and wheel angle."""
    win = max(5, int(round(smooth_s / dt)) | 1)
    xs, ys = _smooth(x, win), _smooth(y, win)
    vx, vy = np.gradient(xs, t), np.gradient(ys, t)
    speed_pos = np.hypot(vx, vy)
    yaw_rec = np.unwrap(yaw)
    yaw_mov = np.unwrap(np.arctan2(vy, vx))
    # Where the car moves, its heading is the direction of motion (less jitter than the tracker's heading).
    yaw_s = np.where(speed_pos > 1.0, yaw_mov, yaw_rec)
    yaw_s = _smooth(np.unwrap(yaw_s), win)
    vs = np.maximum(_smooth(v, win), 0.0)
    a = _smooth(np.gradient(vs, t), win)
    yaw_rate = _smooth(np.gradient(yaw_s, t), win)
    delta = np.arctan(wheelbase_m * yaw_rate / np.maximum(vs, 1.0))
    return Odometry.from_columns({"t": t, "x": xs, "y": ys, "yaw": yaw_s, "v": vs, "a": a, "delta": delta}, source)


MPH = 0.44704  # [m/s]

DEMONSTRATOR_TYPES = ("CAR", "TAXI")
"""CommonRoad obstacle types whose tracks are demonstrations: the planner models a passenger car. Every other
road user (truck, bus, motorcycle, bicycle, pedestrian, ...) is a moving vehicle the planner avoids."""
RED_STATES = ("RED", "RED_YELLOW")
"""traffic-light states in which a line must not be crossed (yellow may be crossed: humans do)"""
RED_GRACE_S = 1.0
"""[s] a car crossing a line within this of its turning red is not running the light (the dilemma zone)"""
RED_RUNNERS = 2
"""a traffic light whose lines at least this many recorded cars cross while red is not the light the recording
drove by: it is left out (a single car may run a red light)"""


def _footprint(shape, x: float, y: float, yaw: float):
    """The shapely geometry a CommonRoad obstacle shape covers at a pose (None where the installed commonroad-io
    cannot place it): ``compute_occupancy`` (commonroad-io 2026) or ``rotate_translate_local`` (before)."""
    try:
        if hasattr(shape, "radius"):  # a circle (commonroad-io 2026.1's own outline of it has half its radius)
            from shapely.geometry import Point

            cx, cy = np.asarray(getattr(shape, "center", (0.0, 0.0)), float)
            c, s = math.cos(yaw), math.sin(yaw)
            return Point(x + c * cx - s * cy, y + s * cx + c * cy).buffer(float(shape.radius), 8)
        if hasattr(shape, "compute_occupancy"):
            from commonroad.scenario.state import InitialState

            occ = shape.compute_occupancy(InitialState(time_step=0, position=np.array([x, y]), orientation=yaw))
            return occ.shapely_object
        return shape.rotate_translate_local(np.array([x, y]), yaw).shapely_object
    except Exception:  # an unknown or degenerate shape: the caller falls back
        return None


def shape_size(shape) -> tuple[float, float]:
    """(length, width) [m] of a road user's shape: the extent of what it covers at heading 0 along and across
    its heading (a rectangle's own length and width, a circle's diameter); 4.5 x 1.8 m where it has none."""
    g = _footprint(shape, 0.0, 0.0, 0.0)
    if g is None or g.is_empty:
        return 4.5, 1.8
    x0, y0, x1, y1 = g.bounds
    return float(x1 - x0), float(y1 - y0)


def _outline_at(shape, x: float, y: float, yaw: float) -> np.ndarray | None:
    """(n, 2) outline (convex hull) of what a shape covers at a pose, None without one."""
    g = _footprint(shape, x, y, yaw)
    if g is None or g.is_empty or g.area <= 0.0:
        return None
    pts = np.asarray(g.convex_hull.exterior.coords, dtype=np.float64)[:-1]
    return pts if len(pts) >= 3 and np.all(np.isfinite(pts)) else None


def _standing(ob, kind: str) -> list[Obstacle]:
    """The obstacle a CommonRoad obstacle that does not move is (``kind``-ID), at its initial state; none where
    it has no usable position or shape."""
    st = ob.initial_state
    pos = np.asarray(getattr(st, "position", (np.nan, np.nan)), float)
    poly = None if pos.shape != (2,) else _outline_at(ob.obstacle_shape, *pos, float(st.orientation or 0.0))
    return [] if poly is None else [Obstacle(f"{kind}-{ob.obstacle_id}", poly)]


def _is_car(ob) -> bool:
    return getattr(ob.obstacle_type, "name", "CAR") in DEMONSTRATOR_TYPES


def _exact(value) -> float:
    """A state attribute as a float (NaN where it is missing or set-valued, e.g. an interval)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _track_arrays(states, dt: float):
    """t, positions (n, 2), heading and speed of a road user's states, sorted by time, one per time step; None
    without two exact positions. Any state type: a point-mass state's speed is the norm of its velocity
    components, and a heading or speed a state does not hold comes from the motion between positions."""
    rows = []
    for st in states:
        try:  # a set-valued position (a shape) is no exact one
            pos = np.asarray(getattr(st, "position", None), dtype=np.float64).reshape(2)
        except (TypeError, ValueError):
            continue
        vel = _exact(getattr(st, "velocity", None))
        if "velocity_y" in getattr(st, "attributes", ()):  # a point-mass state: velocity components
            vel = math.hypot(vel, _exact(st.velocity_y))
        rows.append((_exact(getattr(st, "time_step", None)) * dt, *pos, _exact(getattr(st, "orientation", None)), vel))
    r = np.array([row for row in rows if np.all(np.isfinite(row[:3]))], dtype=np.float64).reshape(-1, 5)
    r = r[np.argsort(r[:, 0], kind="stable")]
    r = r[np.concatenate([[True], np.diff(r[:, 0]) > 0])] if len(r) else r
    if len(r) < 2:
        return None
    t, pos = r[:, 0], r[:, 1:3]
    vx, vy = np.gradient(pos[:, 0], t), np.gradient(pos[:, 1], t)
    yaw, v = r[:, 3], r[:, 4]
    moving = np.unwrap(np.arctan2(vy, vx))
    yaw = np.where(np.isfinite(yaw), yaw, moving)
    v = np.where(np.isfinite(v), np.abs(v), np.hypot(vx, vy))
    return t, pos, yaw, v


def _red_windows(light, dt: float, t_end: float) -> list[tuple[float, float]]:
    """[s] the time windows in [0, t_end] in which a CommonRoad traffic light is red (RED_STATES)."""
    if not getattr(light, "active", True) or light.traffic_light_cycle is None:
        return []
    steps = int(math.ceil(t_end / dt)) + 1
    red = [light.get_state_at_time_step(k).name in RED_STATES for k in range(steps)]
    windows, start = [], None
    for k, r in enumerate(red + [False]):
        if r and start is None:
            start = k
        elif not r and start is not None:
            windows.append((round(start * dt, 6), round(min(k * dt, t_end), 6)))
            start = None
    return windows


def red_crossings(line: StopLine, vehicles, grace_s: float = RED_GRACE_S) -> list[tuple[str, float]]:
    """(vehicle id, time) of every recorded vehicle that crosses ``line`` in its direction of travel while red,
    more than ``grace_s`` after it turned red."""
    a, b = line.points
    d = b - a
    n = np.array([-d[1], d[0]])
    ahead = np.array([math.cos(line.approach_yaw), math.sin(line.approach_yaw)])
    if n @ ahead < 0:
        n = -n
    found = []
    for v in vehicles:
        tr = v.track
        p = np.stack([tr.x, tr.y], axis=1)
        side = (p - a) @ n
        along = ((p - a) @ d) / max(float(d @ d), 1e-9)
        k = np.nonzero((side[:-1] < 0) & (side[1:] >= 0))[0]
        for i in k:
            t = float(tr.t[i])
            heading = np.array([math.cos(tr.yaw[i]), math.sin(tr.yaw[i])])
            if not (-0.25 <= along[i] <= 1.25) or heading @ ahead < 0.7:
                continue
            if any(w0 + grace_s < t <= w1 for w0, w1 in line.red):
                found.append((v.id, t))
                break
    return found


def traffic_light_lines(cr, lanes, vehicles, dt: float, t_end: float, path: Path) -> tuple[list[StopLine], list[str]]:
    """Stop lines of the scenario's traffic lights (a lanelet's stop line, else its end, red in the windows its
    lights are red), and a line of text for each light left out because the recording does not follow it
    (:data:`RED_RUNNERS` recorded cars cross its lines while red)."""
    net = cr.lanelet_network
    lights = {tl.traffic_light_id: tl for tl in net.traffic_lights}
    per_light: dict[int, list[StopLine]] = {}
    for ll in net.lanelets:
        for lid in sorted(ll.traffic_lights or ()):
            if lid not in lights:
                continue
            red = _red_windows(lights[lid], dt, t_end)
            if not red:
                continue
            sl = getattr(ll, "stop_line", None)
            if sl is not None and sl.start is not None and sl.end is not None:
                pts = np.array([sl.start, sl.end], dtype=np.float64)
            else:
                pts = np.array([ll.left_vertices[-1], ll.right_vertices[-1]], dtype=np.float64)
            if not np.all(np.isfinite(pts)) or np.linalg.norm(pts[1] - pts[0]) < 0.1:
                continue
            line = StopLine(f"light-{lid}-lanelet-{ll.lanelet_id}", pts, tuple(red), approach_yaw(pts, lanes))
            per_light.setdefault(lid, []).append(line)
    kept, left_out = [], []
    for lid, lines in sorted(per_light.items()):
        runners: dict[str, float] = {}
        for line in lines:
            for vid, t in red_crossings(line, vehicles):
                runners.setdefault(vid, t)
        if len(runners) >= RED_RUNNERS:
            shown = ", ".join(f"{vid} at {t:.1f} s" for vid, t in sorted(runners.items(), key=lambda r: r[1])[:3])
            left_out.append(
                f"{path.name}: traffic light {lid}: {len(runners)} recorded cars cross its stop line while red "
                f"({shown}); the recording does not follow it, left out"
            )
        else:
            kept += lines
    return kept, left_out


def location_speed_limits() -> dict[str, dict]:
    """configs/speed_limits.toml: per benchmark-id prefix, the posted limit (speed_limit_mph) and its source."""
    import tomllib

    from drive_irl.config import configs_dir

    path = configs_dir() / "speed_limits.toml"
    with open(path, "rb") as f:
        table = tomllib.load(f)
    for key, row in table.items():
        mph = row.get("speed_limit_mph")
        if not isinstance(mph, int | float) or not 1 <= mph <= 200 or not isinstance(row.get("source"), str):
            raise InputError(f"[{key}] needs speed_limit_mph in [1, 200] and a source", path)
    return table


def lanelet_speed_limits(cr, path: Path, override_mps: float | None = None) -> tuple[dict[int, float], str]:
    """Per lanelet id its speed limit [m/s], and where the limits came from: ``override_mps`` when given, else the
    lanelet's MAX_SPEED traffic signs (the lowest), else the location's posted limit (configs/speed_limits.toml)
    for lanelets without one; an InputError when neither gives one. Never from the recorded speeds."""
    net = cr.lanelet_network
    if override_mps is not None:
        return {ll.lanelet_id: float(override_mps) for ll in net.lanelets}, "--speed-limit"
    signs = {}
    for ts in net.traffic_signs:
        for el in ts.traffic_sign_elements:
            if el.traffic_sign_element_id.name == "MAX_SPEED" and el.additional_values:
                try:
                    v = float(el.additional_values[0])
                except ValueError:
                    continue
                if math.isfinite(v) and v > 0:
                    signs[ts.traffic_sign_id] = min(v, signs.get(ts.traffic_sign_id, math.inf))
    limits = {}
    for ll in net.lanelets:
        own = [signs[i] for i in (ll.traffic_signs or ()) if i in signs]
        if own:
            limits[ll.lanelet_id] = min(own)
    if len(limits) == len(net.lanelets):
        return limits, "the file (MAX_SPEED traffic signs)"
    bid = str(cr.scenario_id)
    rows = [k for k in location_speed_limits().items() if bid.startswith(k[0])]
    if not rows:
        raise InputError(
            f"{len(net.lanelets) - len(limits)} lanelet(s) carry no speed limit and {bid} matches no location of "
            f"configs/speed_limits.toml; pass --speed-limit (m/s)",
            path,
        )
    key, row = max(rows, key=lambda kr: len(kr[0]))
    posted = float(row["speed_limit_mph"]) * MPH
    for ll in net.lanelets:
        limits.setdefault(ll.lanelet_id, posted)
    return limits, f"configs/speed_limits.toml [{key}] ({row['source']})" + (" and the file" if signs else "")


SCENARIO_PB = "-SC.pb"
"""the file name ending of a CommonRoad 2024 scenario (protobuf), which names its map and dynamic files"""


def commonroad_files(path: Path) -> dict[str, Path]:
    """The files one CommonRoad scenario is read from: an XML file (2020a) itself; for the 2024 format (protobuf),
    the scenario file NAME-SC.pb and the map and dynamic files it names, beside it. A map or dynamic file given
    alone, or one that is not there, is a one-line error."""
    if path.suffix.lower() != ".pb":
        return {"2020a": path}
    if not path.name.endswith(SCENARIO_PB):
        raise InputError(f"a CommonRoad 2024 map or dynamic file; give its scenario file (NAME{SCENARIO_PB})", path)
    from commonroad.common.file_reader import CommonRoadFileReader

    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            si = CommonRoadFileReader(filename_scenario=str(path)).open_scenario()
    except Exception as e:  # protobuf's parser raises several types
        raise InputError(f"not a readable CommonRoad 2024 scenario file: {type(e).__name__}: {e}", path) from None
    out = {"scenario": path}
    for kind, name in (("map", si.map_id), ("dynamic", si.dynamic_id)):
        f = path.parent / f"{name}.pb"
        if not f.is_file():
            raise InputError(f"its {kind} file {f.name} is not beside it", path)
        out[kind] = f
    return out


def scenario_name(path: Path) -> str:
    """The name a CommonRoad file's scenario is written under: its stem, without a 2024 scenario file's -SC."""
    return path.name[: -len(SCENARIO_PB)] if path.name.endswith(SCENARIO_PB) else path.stem


def import_commonroad(
    path: str | Path, min_duration_s: float = 3.0, speed_limit_mps: float | None = None, max_demos: int | None = None
) -> Scenario:
    """Read a CommonRoad scenario (XML, or a 2024 protobuf scenario with its map) into the project's format."""
    p = Path(path)
    try:
        from commonroad.common.file_reader import CommonRoadFileReader
    except ImportError:
        raise InputError(
            "CommonRoad import needs commonroad-io, a dependency of drive-irl: pip install commonroad-io"
        ) from None
    if not p.is_file():
        raise InputError("file not found", p)
    check_size(p, "commonroad")
    if p.suffix.lower() == ".xml":
        with p.open("rb") as fh:
            head = fh.read(4096).decode("utf-8", "replace")
        root = re.search(r"<([A-Za-z_][\w.-]*)", re.sub(r"<\?.*?\?>|<!--.*?-->|<!DOCTYPE[^>]*>", "", head, flags=re.S))
        if root is None or root.group(1) != "commonRoad":
            raise InputError(f"not a CommonRoad file: its root element is <{root.group(1) if root else '?'}>", p)
    parts = commonroad_files(p)
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            if p.suffix.lower() == ".pb":
                cr = CommonRoadFileReader(**{f"filename_{k}": str(f) for k, f in parts.items()}).open_all()[0]
            else:
                cr, _ = CommonRoadFileReader(str(p)).open()
    except Exception as e:  # the reader raises many types on malformed files
        raise InputError(f"not a readable CommonRoad scenario: {type(e).__name__}: {e}", p) from None
    dt = float(cr.dt)
    net = cr.lanelet_network
    if not net.lanelets:
        raise InputError("the scenario has no lanelets", p)
    for ll in net.lanelets:  # before any geometry is computed from them
        for side in ("left_vertices", "right_vertices", "center_vertices"):
            pts = np.asarray(getattr(ll, side), dtype=np.float64)
            if pts.ndim != 2 or len(pts) < 2 or not np.all(np.isfinite(pts)) or np.abs(pts).max() > COORD_MAX_M:
                raise InputError(
                    f"lanelet {ll.lanelet_id}: {side} must be 2 or more finite points within {COORD_MAX_M:g} m", p
                )
    demos, vehicles, obstacles, notes = [], [], [], []
    for ob in sorted(cr.static_obstacles, key=lambda o: o.obstacle_id):
        obstacles += _standing(ob, "static")
    for ob in sorted(cr.dynamic_obstacles, key=lambda o: o.obstacle_id):
        traj = getattr(ob.prediction, "trajectory", None)  # None for a parked car without a prediction
        states = [ob.initial_state] + list(getattr(traj, "state_list", []) or [])
        if len(states) < 2:  # a road user without a track stands where it is
            obstacles += _standing(ob, "standing")
            continue
        arrays = _track_arrays(states, dt)
        if arrays is None:
            notes.append(f"{p.name}: road user {ob.obstacle_id}: its states hold no usable exact position; left out")
            continue
        t, pos, yaw, v = arrays
        odo = track_to_odometry(t, pos[:, 0], pos[:, 1], yaw, np.abs(v), dt, f"{p.name}: vehicle {ob.obstacle_id}")
        length, width = shape_size(ob.obstacle_shape)
        vid = f"vehicle-{ob.obstacle_id}"
        vehicles.append(Vehicle(vid, float(np.clip(length, 0.3, 30.0)), float(np.clip(width, 0.3, 5.0)), odo))
        if _is_car(ob) and len(t) >= 3 and t[-1] - t[0] >= min_duration_s:
            demos.append(Demonstration(vid, odo, "ngsim"))
    if max_demos is not None:
        demos = demos[:max_demos]
    limits, source = lanelet_speed_limits(cr, p, speed_limit_mps)
    lanes = []
    edges = []
    for ll in net.lanelets:
        left, right = np.asarray(ll.left_vertices, float), np.asarray(ll.right_vertices, float)
        c = np.asarray(ll.center_vertices, float)
        w = np.linalg.norm(left - right, axis=1) if len(left) == len(right) else None
        if w is None or len(c) != len(w):
            c = 0.5 * (left + right) if len(left) == len(right) else c
            w = np.full(len(c), float(np.median(np.linalg.norm(left[:1] - right[:1], axis=1))))
        w = np.maximum(w, 0.5)
        lanes.append(
            Lane(
                f"lanelet-{ll.lanelet_id}",
                c,
                w,
                limits[ll.lanelet_id],
                0.0,
                f"lanelet-{ll.adj_left}" if ll.adj_left is not None and ll.adj_left_same_direction else None,
                f"lanelet-{ll.adj_right}" if ll.adj_right is not None and ll.adj_right_same_direction else None,
            )
        )
        if ll.adj_left is None:
            edges.append(left)
        if ll.adj_right is None:
            edges.append(right)
    ids = {ln.id for ln in lanes}
    lanes = [
        Lane(
            ln.id,
            ln.centerline,
            ln.width_m,
            ln.speed_limit_mps,
            ln.cost,
            ln.left_neighbor if ln.left_neighbor in ids else None,
            ln.right_neighbor if ln.right_neighbor in ids else None,
        )
        for ln in lanes
    ]
    t_end = max([float(vh.track.t[-1]) for vh in vehicles] + [0.0]) + 60.0
    stops, left_out = traffic_light_lines(cr, tuple(lanes), vehicles, dt, t_end, p)
    notes += left_out
    sc = Scenario(
        safe_name(str(cr.scenario_id), "commonroad"),
        tuple(lanes),
        tuple(edges),
        stop_lines=tuple(stops),
        obstacles=tuple(obstacles),
        demonstrations=tuple(demos),
        vehicles=tuple(vehicles),
        meta={
            "source": p.name,
            "source_sha256": hashlib.sha256(b"".join(f.read_bytes() for f in parts.values())).hexdigest(),
            "importer": "commonroad",
            "dt_s": dt,
            "speed_limit_mps": sorted(set(limits.values())),
            "speed_limit_source": source,
            "recorded_vehicles": len(cr.dynamic_obstacles),
            "recorded_cars": sum(
                getattr(o.obstacle_type, "name", "CAR") in DEMONSTRATOR_TYPES for o in cr.dynamic_obstacles
            ),
            "import_warnings": notes,
        },
    )
    # what import writes, the reader takes: the same validation (finite, bounded coordinates, lanes of length)
    scenario_from_dict(json.loads(json.dumps(scenario_to_dict(sc))), p, p.parent)
    return sc
