"""CommonRoad XML import (optional extra ``commonroad``): lanelets become lanes and road edges, every recorded
vehicle becomes a moving vehicle of the scenario (its real length and width, its smoothed track), and each one
with a long enough track also a demonstration (of the same id: its own car is left out of its cycles). NGSIM
jitter is smoothed before derivatives."""

from __future__ import annotations

import contextlib
import hashlib
import io
import math
from pathlib import Path

import numpy as np
from scipy.signal import savgol_filter

from drive_irl.errors import InputError

from .odometry import WHEELBASE_M, Odometry
from .scenario import Demonstration, Lane, Scenario, Vehicle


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


def import_commonroad(
    path: str | Path, min_duration_s: float = 3.0, speed_limit_mps: float | None = None, max_demos: int | None = None
) -> Scenario:
    """Read a CommonRoad scenario into the project's format (needs ``pip install drive-irl[commonroad]``)."""
    p = Path(path)
    try:
        from commonroad.common.file_reader import CommonRoadFileReader
    except ImportError:
        raise InputError("CommonRoad import needs the extra: pip install -e '.[commonroad]'") from None
    if not p.is_file():
        raise InputError("file not found", p)
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            cr, _ = CommonRoadFileReader(str(p)).open()
    except Exception as e:  # the reader raises many types on malformed XML
        raise InputError(f"not a readable CommonRoad scenario: {type(e).__name__}: {e}", p) from None
    dt = float(cr.dt)
    net = cr.lanelet_network
    if not net.lanelets:
        raise InputError("the scenario has no lanelets", p)
    demos, vehicles = [], []
    for ob in sorted(cr.dynamic_obstacles, key=lambda o: o.obstacle_id):
        traj = getattr(ob.prediction, "trajectory", None)  # None for a parked car without a prediction
        states = [ob.initial_state] + list(getattr(traj, "state_list", []) or [])
        if len(states) < 2:
            continue
        t = np.array([s.time_step * dt for s in states], dtype=np.float64)
        pos = np.array([s.position for s in states], dtype=np.float64)
        yaw = np.array([float(s.orientation) for s in states])
        v = np.array([float(getattr(s, "velocity", 0.0) or 0.0) for s in states])
        order = np.argsort(t)
        t, pos, yaw, v = t[order], pos[order], yaw[order], v[order]
        keep = np.concatenate([[True], np.diff(t) > 0])
        t, pos, yaw, v = t[keep], pos[keep], yaw[keep], v[keep]
        if not np.all(np.isfinite(pos)) or not np.all(np.isfinite(v)):
            continue
        if len(t) < 2:
            continue
        odo = track_to_odometry(t, pos[:, 0], pos[:, 1], yaw, np.abs(v), dt, f"{p.name}: vehicle {ob.obstacle_id}")
        length = float(getattr(ob.obstacle_shape, "length", 4.5) or 4.5)
        width = float(getattr(ob.obstacle_shape, "width", 1.8) or 1.8)
        vid = f"vehicle-{ob.obstacle_id}"
        vehicles.append(Vehicle(vid, float(np.clip(length, 0.5, 30.0)), float(np.clip(width, 0.3, 5.0)), odo))
        if len(t) >= 3 and t[-1] - t[0] >= min_duration_s:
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
    return Scenario(
        str(cr.scenario_id),
        tuple(lanes),
        tuple(edges),
        demonstrations=tuple(demos),
        vehicles=tuple(vehicles),
        meta={
            "source": p.name,
            "source_sha256": hashlib.sha256(p.read_bytes()).hexdigest(),
            "importer": "commonroad",
            "dt_s": dt,
            "speed_limit_mps": sorted(set(limits.values())),
            "speed_limit_source": source,
            "recorded_vehicles": len(cr.dynamic_obstacles),
        },
    )
