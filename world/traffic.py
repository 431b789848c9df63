"""Other road users: their predicted poses over a cycle's horizon (the per-cycle vehicle upload of the planner),
the oriented-box collision check and the gaps the traffic features measure, in NumPy (the kernels' twins live in
planner_warp/reference/expansion.py and use :func:`boxes_overlap` from here)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drive_irl.config import Config

from .scenario import Vehicle

PREDICTIONS = ("log", "constant_velocity")
"""prediction models of the other vehicles over a cycle's horizon ([traffic] prediction)"""


def predict(vehicle: Vehicle, times: np.ndarray, t0: float, model: str) -> np.ndarray:
    """(n, 5) float64 x, y, yaw, v and presence (1 / 0) of ``vehicle`` at ``times`` for a cycle starting at t0.

    log: its recorded track, at constant velocity (heading and speed of its last sample) beyond the track's end,
    absent before its start. constant_velocity: from its pose at t0 (absent when it is not in the scene at t0)."""
    tr = vehicle.track
    times = np.asarray(times, dtype=np.float64)
    if model == "constant_velocity":
        if t0 < tr.t[0]:
            return np.zeros((len(times), 5))
        base = np.full(len(times), min(t0, tr.t[-1]))
    elif model == "log":
        base = np.clip(times, tr.t[0], tr.t[-1])
    else:
        raise ValueError(f"unknown prediction {model!r}; known: {', '.join(PREDICTIONS)}")
    s = tr.at(base, ("x", "y", "yaw", "v"))
    ahead = np.maximum(times - base, 0.0)
    x = s["x"] + s["v"] * np.cos(s["yaw"]) * ahead
    y = s["y"] + s["v"] * np.sin(s["yaw"]) * ahead
    present = (times >= tr.t[0]).astype(np.float64)
    return np.stack([x, y, s["yaw"], s["v"], present], axis=1)


@dataclass
class TrafficInputs:
    """The vehicles uploaded for one cycle, nearest first (world coordinates)."""

    ids: list[str]
    sizes: np.ndarray
    """(V, 4) float32 by drive_irl.layout.VEHICLE_COLUMNS"""
    poses: np.ndarray
    """(n_odo, V, 4) float64 by drive_irl.layout.POSE_COLUMNS, at every sub-step time of the cycle"""
    speeds: np.ndarray
    """(n_odo, V) float32 [m/s], -1 where the vehicle is not in the scene"""

    @property
    def n(self) -> int:
        return len(self.ids)


def idm_acceleration(
    v: float,
    v_des: float,
    gap: float,
    v_lead: float,
    accel: float,
    decel: float,
    time_gap: float,
    min_gap: float,
    delta: float = 4.0,
) -> float:
    """The intelligent driver model's acceleration [m/s^2] at speed v towards v_des [m/s] behind a leader ``gap``
    [m] ahead (bumper to bumper, inf for none) driving at v_lead, with comfortable acceleration and deceleration,
    time gap [s] and standstill gap [m] (Treiber, Hennecke and Helbing 2000)."""
    acc = accel * (1.0 - (max(v, 0.0) / max(v_des, 0.5)) ** delta)
    if math.isfinite(gap):
        s_star = min_gap + max(v * time_gap + v * (v - v_lead) / (2 * math.sqrt(accel * decel)), 0.0)
        acc -= accel * (s_star / max(gap, 0.1)) ** 2
    return acc


def substep_times(t0: float, cfg: Config) -> np.ndarray:
    """The H n_sub sub-step end times of a cycle starting at t0 (the times the odometry is sampled at)."""
    pc = cfg.planner
    dt = pc.transition_s / pc.substeps
    return t0 + dt * np.arange(1, pc.horizon_steps * pc.substeps + 1)


def in_corridor(lateral: np.ndarray, half_width: np.ndarray, cfg: Config) -> np.ndarray:
    """A vehicle whose centre is ``lateral`` [m] beside the ego's axis is in the ego's corridor."""
    return np.abs(lateral) < 0.5 * cfg.vehicle.width_m + half_width + cfg.traffic.corridor_m


class VehicleIndex:
    """A scenario's vehicles prepared for :func:`traffic_inputs` under log replay: every track concatenated (with
    the slopes np.interp uses), so the predictions of many vehicles at many times are a few array operations
    (:meth:`predict_log`, equal to :func:`predict` bit for bit), and a coarse index over time (each vehicle's
    position on a grid of ``step`` seconds and a bound on its speed, recorded and between samples), so a cycle
    passes over the vehicles that cannot come within its reach (:meth:`near`). Conservative: a vehicle within
    reach at some sub-step time t is within vmax step of its position at the first grid time >= t, so the
    cycle's inputs are the same as without the index."""

    def __init__(self, vehicles, horizon_s: float, step: float = 1.0):
        self.vehicles = list(vehicles)
        self.step = float(step)
        tracks = [v.track for v in self.vehicles]
        lens = np.array([len(tr.t) for tr in tracks], dtype=np.int64)
        self.offset = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
        self.last = self.offset + lens - 1
        cat = lambda k: np.concatenate([getattr(tr, k) for tr in tracks]) if tracks else np.zeros(0)  # noqa: E731
        self.t = cat("t").astype(np.float64)
        self.f = np.stack([cat(k).astype(np.float64) for k in ("x", "y", "yaw", "v")]).reshape(4, -1)
        """(4, samples) x, y, yaw, v of every track, concatenated"""
        # np.interp's slopes, (f[j+1] - f[j]) / (t[j+1] - t[j]); the last sample of each track has none (0)
        self.slope = np.zeros_like(self.f)
        with np.errstate(divide="ignore", invalid="ignore"):
            self.slope[:, :-1] = np.diff(self.f, axis=1) / np.diff(self.t)
        self.slope[:, self.last] = 0.0
        # (vehicle, time) keys in lexicographic order, as complex numbers (numpy orders them by real part, then
        # imaginary part): one searchsorted finds every vehicle's sample interval, exactly
        self.keys = np.repeat(np.arange(len(tracks), dtype=np.float64), lens) + 1j * self.t
        self.t_first = self.t[self.offset] if tracks else np.zeros(0)
        self.t_last = self.t[self.last] if tracks else np.zeros(0)
        self.max_size = max((v.length_m + v.width_m for v in self.vehicles), default=0.0)
        if not self.vehicles:
            self.grid0 = 0.0
            self.pos = np.zeros((0, 1, 2))
            self.present = np.zeros((0, 1), dtype=bool)
            self.slack = np.zeros(0)
            return
        lo = float(self.t_first.min()) - self.step
        hi = float(self.t_last.max()) + horizon_s + 2 * self.step
        self.grid0 = lo
        grid = lo + self.step * np.arange(int(math.ceil((hi - lo) / self.step)) + 1)
        pr = self.predict_log(np.arange(len(self.vehicles)), grid)  # (V, G, 5)
        self.pos = pr[..., :2]
        self.present = pr[..., 4] > 0
        vmax = []
        for tr in tracks:
            seg = np.hypot(np.diff(tr.x), np.diff(tr.y)) / np.maximum(np.diff(tr.t), 1e-9) if len(tr.t) > 1 else [0.0]
            vmax.append(max(float(np.max(np.abs(tr.v))), float(np.max(seg))))
        self.slack = np.asarray(vmax) * self.step + 0.5 * np.array([v.length_m for v in self.vehicles]) + 1e-6

    def predict_log(self, which: np.ndarray, times: np.ndarray) -> np.ndarray:
        """(len(which), n, 5) :func:`predict` of the vehicles ``which`` (indices) at ``times`` under log replay,
        with np.interp's arithmetic (the sample at t[j] where a time falls on it, else f[j] + slope (t - t[j])),
        so the result equals predict's bit for bit. ``times``: (n,) for every vehicle, or (len(which), n) each
        its own."""
        times = np.asarray(times, dtype=np.float64)
        times = times if times.ndim == 2 else times[None, :]
        which = np.asarray(which, dtype=np.int64)
        base = np.minimum(np.maximum(times, self.t_first[which][:, None]), self.t_last[which][:, None])
        # the last sample at or before base within the vehicle's own track
        j = np.searchsorted(self.keys, which.astype(np.float64)[:, None] + 1j * base, side="right") - 1
        tj = self.t[j]
        exact = (tj == base) | (j >= self.last[which][:, None])
        fj = self.f[:, j]  # (4, V, n) x, y, yaw, v at the samples
        x, y, yaw, v = np.where(exact, fj, self.slope[:, j] * (base - tj) + fj)
        ahead = np.maximum(times - base, 0.0)
        out = np.empty((*base.shape, 5))
        out[..., 0] = x + v * np.cos(yaw) * ahead
        out[..., 1] = y + v * np.sin(yaw) * ahead
        out[..., 2] = yaw
        out[..., 3] = v
        out[..., 4] = times >= self.t_first[which][:, None]
        return out

    def poses_at(self, times: np.ndarray, exclude: str | None = None) -> list[list[tuple]]:
        """:func:`poses_at` at each of ``times`` (the same poses bit for bit), from one :meth:`predict_log`."""
        pr = self.predict_log(np.arange(len(self.vehicles)), times)  # (V, n, 5)
        return [
            [
                (veh, *p[:4])
                for veh, p in zip(self.vehicles, pr[:, k].tolist(), strict=True)
                if p[4] > 0 and veh.id != exclude
            ]
            for k in range(pr.shape[1])
        ]

    def near(self, x: float, y: float, t0: float, t1: float, reach: float) -> np.ndarray:
        """Indices of the vehicles that may come within ``reach`` + half their length of (x, y) at a time in
        [t0, t1] (every vehicle where the window is outside the grid)."""
        k0 = int(math.floor((t0 - self.grid0) / self.step)) - 1
        k1 = int(math.ceil((t1 - self.grid0) / self.step)) + 1
        if k0 < 0 or k1 >= self.pos.shape[1]:
            return np.arange(len(self.vehicles))
        p = self.pos[:, k0 : k1 + 1]
        d = np.where(self.present[:, k0 : k1 + 1], np.hypot(p[..., 0] - x, p[..., 1] - y), np.inf).min(axis=1)
        return np.flatnonzero(d <= reach + self.slack)


def traffic_inputs(
    vehicles, ego: dict, t0: float, cfg: Config, exclude: str | None = None, index: VehicleIndex | None = None
) -> TrafficInputs:
    """The at most ``[traffic] max_vehicles`` vehicles nearest the ego over the cycle's horizon (within its reach),
    predicted by ``[traffic] prediction``; ``exclude``: the id of the ego's own recorded car; ``index``: a
    :class:`VehicleIndex` of ``vehicles`` (the same result, sooner, under log replay)."""
    tc = cfg.traffic
    times = substep_times(t0, cfg)
    x0, y0, yaw0 = float(ego["x"]), float(ego["y"]), float(ego["yaw"])
    v0 = max(float(ego.get("v", 0.0)), 0.0)
    th = cfg.planner.horizon_s
    reach = min(cfg.vehicle.speed_max_mps * th, v0 * th + 0.5 * cfg.vehicle.accel_max_mps2 * th * th) + 20.0
    log = tc.prediction == "log"
    # under log replay one prediction serves the sub-step times and the pose at t0 (np.interp is element-wise)
    ask = np.concatenate([[t0], times]) if log else times
    if index is not None and log:
        near = index.near(x0, y0, float(times[0]), float(times[-1]), reach)
        near = np.array([i for i in near if index.vehicles[i].id != exclude], dtype=np.int64)
        cands = [index.vehicles[i] for i in near]
        pr_all = index.predict_log(near, ask)  # (V, len(ask), 5)
    else:
        cands = [v for v in vehicles if v.id != exclude]
        pr_all = np.array([predict(v, ask, t0, tc.prediction) for v in cands]).reshape(len(cands), len(ask), 5)
    at_t0 = pr_all[:, 0] if log else None
    pr_all = pr_all[:, 1:] if log else pr_all
    # each vehicle's closest approach to the ego's start over the horizon, where it is in the scene
    here = pr_all[..., 4] > 0
    d = np.where(here, np.hypot(pr_all[..., 0] - x0, pr_all[..., 1] - y0), np.inf).min(axis=1)
    lengths = np.array([v.length_m for v in cands])
    keep = np.flatnonzero(here.any(axis=1) & (d <= reach + 0.5 * lengths))
    keep = keep[np.argsort(d[keep], kind="stable")][: tc.max_vehicles]  # nearest first, ties in scenario order
    found = [cands[i] for i in keep]
    pr = pr_all[keep]  # (F, n_odo, 5)
    start = at_t0[keep] if log else np.array([predict(v, np.array([t0]), t0, "log")[0] for v in found]).reshape(-1, 5)
    c0, s0 = math.cos(yaw0), math.sin(yaw0)
    lat = -(start[:, 0] - x0) * s0 + (start[:, 1] - y0) * c0
    half_w = np.array([0.5 * v.width_m for v in found])
    other = (start[:, 4] == 0) | ~in_corridor(lat, half_w, cfg)
    sizes = np.zeros((len(found), 4), np.float32)
    sizes[:, 0] = [0.5 * v.length_m for v in found]
    sizes[:, 1] = half_w
    sizes[:, 2] = other
    poses = np.empty((len(times), len(found), 4), np.float64)
    poses[..., 0] = pr[..., 0].T
    poses[..., 1] = pr[..., 1].T
    for i in range(len(found)):  # per vehicle, as its own strided row: the same cos and sin to the last bit
        poses[:, i, 2] = np.cos(pr[i, :, 2])
        poses[:, i, 3] = np.sin(pr[i, :, 2])
    speeds = np.where(pr[..., 4] > 0, pr[..., 3], -1.0).T.astype(np.float32)
    return TrafficInputs([v.id for v in found], sizes, poses, speeds)


def boxes_overlap(ax, ay, ac, as_, ahl, ahw, bx, by, bc, bs, bhl, bhw):
    """Separating-axis test of two oriented boxes (centre, cos and sin of the heading, half length and width);
    element-wise over broadcast arrays, float32 like the kernel (kernels.expansion.boxes_overlap)."""
    f = np.float32
    dx, dy = f(bx) - f(ax), f(by) - f(ay)
    c = np.abs(ac * bc + as_ * bs)
    s = np.abs(as_ * bc - ac * bs)
    sep = np.abs(dx * ac + dy * as_) > ahl + bhl * c + bhw * s
    sep |= np.abs(-dx * as_ + dy * ac) > ahw + bhl * s + bhw * c
    sep |= np.abs(dx * bc + dy * bs) > bhl + ahl * c + ahw * s
    sep |= np.abs(-dx * bs + dy * bc) > bhw + ahl * s + ahw * c
    return ~sep


def hits(ego: dict[str, np.ndarray], inputs: TrafficInputs, cfg: Config) -> tuple[list[str], list[str]]:
    """The uploaded vehicles (``inputs``, every sub-step time of a cycle) whose boxes, grown by the traffic margin,
    overlap the ego on its sub-step states ``ego`` (x, y, yaw at those times): the check ``evaluate`` applies to
    the selected policy. Returns (collisions, follower contacts): with ``[traffic] ignore_followers`` a contact
    is a follower's when, at its first sub-step, the vehicle is behind the ego's rear and was in its corridor at
    the cycle's start (the kernels' rule: a replayed car cannot react to the ego braking in front of it); every
    other contact is a collision."""
    m = cfg.traffic.margin_m
    hl, hw = 0.5 * cfg.vehicle.length_m + m, 0.5 * cfg.vehicle.width_m + m
    n = inputs.poses.shape[0]
    if inputs.n == 0:
        return [], []
    ex, ey, yaw = (np.asarray(ego[k][:n], dtype=np.float64)[:, None] for k in ("x", "y", "yaw"))
    p = inputs.poses[: len(ex)]
    rx, ry = p[..., 0] - ex, p[..., 1] - ey  # relative to the ego (float64 world, then float32 like the kernel)
    c, s = np.cos(yaw).astype(np.float32), np.sin(yaw).astype(np.float32)
    hit = boxes_overlap(
        np.float32(0),
        np.float32(0),
        c,
        s,
        np.float32(hl),
        np.float32(hw),
        rx.astype(np.float32),
        ry.astype(np.float32),
        p[..., 2].astype(np.float32),
        p[..., 3].astype(np.float32),
        inputs.sizes[:, 0] + np.float32(m),
        inputs.sizes[:, 1] + np.float32(m),
    )
    hit &= inputs.speeds[: len(ex)] >= 0  # present in the scene
    along = rx * c + ry * s
    follower = (along <= -0.5 * cfg.vehicle.length_m) & (inputs.sizes[:, 2] < 0.5) & bool(cfg.traffic.ignore_followers)
    touched = hit.any(axis=0)
    first = np.argmax(hit, axis=0)  # the first sub-step of each vehicle's contact decides whose it is
    rear = touched & follower[first, np.arange(inputs.n)]
    return [inputs.ids[i] for i in np.flatnonzero(touched & ~rear)], [inputs.ids[i] for i in np.flatnonzero(rear)]


def poses_at(vehicles, t: float, exclude: str | None = None) -> list[tuple[Vehicle, float, float, float, float]]:
    """(vehicle, x, y, yaw, v) of every vehicle in the scene at time t: on its recorded track, at constant velocity
    beyond its end (the world of log replay and of closed-loop ``plan``)."""
    out = []
    for veh in vehicles:
        if veh.id == exclude or t < veh.track.t[0]:
            continue
        x, y, yaw, v, _ = predict(veh, np.array([t]), t, "log")[0]
        out.append((veh, float(x), float(y), float(yaw), float(v)))
    return out


def overlapping_at(
    vehicles,
    pose: dict,
    t: float,
    cfg: Config,
    exclude: str | None = None,
    index: VehicleIndex | None = None,
    here: list[tuple] | None = None,
) -> list[str]:
    """Ids of the vehicles whose boxes (grown by the traffic margin) overlap the ego at ``pose`` at time t
    (``index``: a :class:`VehicleIndex` of ``vehicles``, or ``here``: their :func:`poses_at` at t, exclude applied;
    either gives the same result sooner)."""
    m = cfg.traffic.margin_m
    hl, hw = 0.5 * cfg.vehicle.length_m + m, 0.5 * cfg.vehicle.width_m + m
    c, s = math.cos(float(pose["yaw"])), math.sin(float(pose["yaw"]))
    ex, ey = float(pose["x"]), float(pose["y"])
    if here is not None:
        pass
    elif index is None:
        here = poses_at(vehicles, t, exclude)
    else:
        near = [
            i for i in index.near(ex, ey, t, t, hl + hw + index.max_size + 2 * m) if index.vehicles[i].id != exclude
        ]
        pr = index.predict_log(np.array(near, dtype=np.int64), np.array([t]))[:, 0]
        here = [(index.vehicles[i], *(float(q) for q in p[:4])) for i, p in zip(near, pr, strict=True) if p[4] > 0]
    out = []
    for veh, x, y, yaw, _ in here:
        if math.hypot(x - ex, y - ey) > hl + hw + veh.length_m + veh.width_m + 2 * m:
            continue
        bhl, bhw = 0.5 * veh.length_m + m, 0.5 * veh.width_m + m
        if bool(boxes_overlap(ex, ey, c, s, hl, hw, x, y, math.cos(yaw), math.sin(yaw), bhl, bhw)):
            out.append(veh.id)
    return out


def gaps(
    vehicles, pose: dict, t: float, cfg: Config, exclude: str | None = None, here: list[tuple] | None = None
) -> tuple[float, float]:
    """Bumper-to-bumper gap [m] to the nearest vehicle ahead in the ego's corridor at time t and its time headway
    gap / v [s] (inf where there is none; metrics of ``plan``). ``here``: the vehicles' :func:`poses_at` at t,
    exclude applied, where the caller has them."""
    x, y, yaw, v = (float(pose[k]) for k in ("x", "y", "yaw", "v"))
    c, s = math.cos(yaw), math.sin(yaw)
    best = math.inf
    for veh, qx, qy, _, _ in poses_at(vehicles, t, exclude) if here is None else here:
        rx, ry = qx - x, qy - y
        along, lat = rx * c + ry * s, -rx * s + ry * c
        if along > 0 and bool(in_corridor(np.array([lat]), 0.5 * veh.width_m, cfg)[0]):
            best = min(best, along - 0.5 * cfg.vehicle.length_m - 0.5 * veh.length_m)
    thw = best / max(v, 0.1) if math.isfinite(best) else math.inf
    return best, thw
