"""Reactive other vehicles for closed-loop ``plan`` (``[traffic] agents = "idm"``).

Each vehicle replays its recorded track on its recorded path, with a delay that starts at zero. At every sub-step
it drives at its replay's speed unless the intelligent driver model (:func:`~.traffic.idm_acceleration`) asks for
less behind a leader on its path: the ego, or another vehicle held back more than itself. Held back, it falls
behind its recording (its delay grows); free again, it accelerates by the model back to its replay's speed and
replays the rest of its track that much later. So a vehicle no one disturbs drives exactly as recorded, and one
behind a vehicle held back no more than itself needs no reaction: both replay the same recorded moment or it
trails it, at least as far behind as the recording had it. The planner sees each vehicle as its recording
delayed by the vehicle's current delay (``[traffic] prediction`` applies to that track)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from drive_irl.config import Config

from .odometry import Odometry
from .scenario import Vehicle
from .traffic import idm_acceleration, predict

LATERAL_SLACK_M = 0.5
"""[m] a body is on an agent's path when the lateral gap between the two is below this"""
LOOK_AHEAD_M = 150.0  # [m] leaders farther ahead are not looked at
EMERGENCY_DECEL_MPS2 = 8.0  # [m/s^2] an agent brakes at most this hard
SYNC_MPS = 0.1  # [m/s] an agent recovering from a hold-up replays again within this of its replay's speed
REACT_MPS2 = 0.2
"""[m/s^2] a replaying agent reacts to a leader once the model's pull of it (the interaction term) exceeds this"""


@dataclass
class _Agent:
    veh: Vehicle
    s: np.ndarray
    """(n,) arc length [m] of the recorded track at its samples"""
    tau: float = 0.0
    """[s] how far behind its recording it drives"""
    v: float | None = None
    """[m/s] its speed while it does not replay (held back or recovering), None while it replays"""
    rows: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    """(t, x, y, yaw, v) driven"""

    def arc(self, u):
        """Arc length [m] at recording time(s) u (at constant velocity beyond the track's end)."""
        tr = self.veh.track
        return np.interp(u, tr.t, self.s) + float(tr.v[-1]) * np.maximum(np.asarray(u) - float(tr.t[-1]), 0.0)

    def time_at(self, s_target: float, u0: float, u1: float) -> float:
        """The last recording time in [u0, u1] at which the arc length is at most ``s_target`` (u0 where it is
        beyond it already): where the recording stands still there, the latest moment of it, so an agent that
        waits where its recording waited falls no further behind."""
        tr = self.veh.track
        inner = tr.t[(tr.t > u0) & (tr.t < u1)]
        us = np.concatenate([[u0], inner, [u1]])
        ss = self.arc(us)
        k = int(np.searchsorted(ss, s_target, side="right"))
        if k == 0:
            return u0
        if k >= len(us):
            return u1
        return float(us[k - 1] + (us[k] - us[k - 1]) * (s_target - ss[k - 1]) / (ss[k] - ss[k - 1]))


class ReactiveTraffic:
    """The scenario's vehicles (``exclude``: the ego's own recorded car) as reactive agents."""

    def __init__(self, vehicles, cfg: Config, exclude: str | None = None):
        self.cfg = cfg
        self.agents = []
        for veh in vehicles:
            if veh.id == exclude:
                continue
            tr = veh.track
            s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(tr.x), np.diff(tr.y)))])
            self.agents.append(_Agent(veh, s))

    def _pose(self, ag: _Agent, t: float) -> tuple[float, float, float, float, float]:
        """x, y, yaw, v, presence of an agent at scenario time t (its recording at t - tau)."""
        x, y, yaw, v, here = predict(ag.veh, np.array([t - ag.tau]), t - ag.tau, "log")[0]
        return float(x), float(y), float(yaw), float(v if ag.v is None else ag.v), float(here)

    def vehicles(self, t_now: float) -> list[Vehicle]:
        """Each agent as the planner sees it at scenario time ``t_now``: its recording delayed by its current
        delay; one held back or recovering at its current speed along its recorded path over the horizon."""
        out = []
        for ag in self.agents:
            if ag.v is None:
                out.append(ag.veh if ag.tau == 0.0 else replace(ag.veh, track=_shifted(ag.veh.track, ag.tau)))
                continue
            dt = np.arange(0.0, self.cfg.planner.horizon_s + 1.0 + 1e-9, 0.1)
            arcs = float(ag.arc(t_now - ag.tau)) + ag.v * dt
            u = np.array([ag.time_at(a, t_now - ag.tau, t_now - ag.tau + 2.0 * float(dt[-1]) + 60.0) for a in arcs])
            q = predict(ag.veh, u, float(u[0]), "log")
            yaw = np.unwrap(q[:, 2])
            out.append(replace(ag.veh, track=Odometry(t_now + dt, q[:, 0], q[:, 1], yaw, np.full(len(dt), ag.v))))
        return out

    def advance(self, t_now: float, ego: dict[str, np.ndarray]) -> list[list[tuple]]:
        """Drive every agent from scenario time ``t_now`` along with the ego's executed sub-step states ``ego``
        (times from t_now, index 0 then): each step reacts to the ego and the agents at its start. Returns, per
        sample time after index 0, the (vehicle, x, y, yaw, v) of the agents in the scene, as
        :func:`~.traffic.poses_at` gives them."""
        c = self.cfg
        ego_hl, ego_hw = 0.5 * c.vehicle.length_m, 0.5 * c.vehicle.width_m
        out = []
        for ag in self.agents:  # where each agent starts the drive
            if not ag.rows:
                x, y, yw, v, pr = self._pose(ag, t_now)
                if pr > 0:
                    ag.rows.append((t_now, x, y, yw, v))
        for k in range(1, len(ego["t"])):
            t0, dt = t_now + float(ego["t"][k - 1]), float(ego["t"][k] - ego["t"][k - 1])
            poses = [self._pose(ag, t0) for ag in self.agents]
            here = np.array([p[4] > 0 for p in poses], dtype=bool)
            xy = np.array([[p[0], p[1]] for p in poses]).reshape(-1, 2)
            yaw = np.array([p[2] for p in poses])
            vel = np.array([p[3] for p in poses])
            hl = np.array([0.5 * ag.veh.length_m for ag in self.agents])
            hw = np.array([0.5 * ag.veh.width_m for ag in self.agents])
            tau = np.array([ag.tau for ag in self.agents])
            ex, ey, eyaw, ev = (float(ego[q][k - 1]) for q in ("x", "y", "yaw", "v"))
            for i, ag in enumerate(self.agents):
                if not here[i]:
                    continue
                ci, si = math.cos(yaw[i]), math.sin(yaw[i])
                # leaders: the ego, and the agents held back more than this one
                cand = np.flatnonzero(here & (tau > ag.tau + 1e-9))
                lx = np.concatenate([[ex], xy[cand, 0]]) - xy[i, 0]
                ly = np.concatenate([[ey], xy[cand, 1]]) - xy[i, 1]
                along = lx * ci + ly * si
                lat = -lx * si + ly * ci
                lhl = np.concatenate([[ego_hl], hl[cand]])
                lhw = np.concatenate([[ego_hw], hw[cand]])
                lv = np.concatenate([[ev * math.cos(eyaw - yaw[i])], vel[cand] * np.cos(yaw[cand] - yaw[i])])
                on_path = (along > 0) & (along < LOOK_AHEAD_M) & (np.abs(lat) < hw[i] + lhw + LATERAL_SLACK_M)
                gap, v_lead = math.inf, 0.0
                if on_path.any():
                    g = along - hl[i] - lhl
                    j = int(np.argmin(np.where(on_path, g, np.inf)))
                    gap, v_lead = float(g[j]), float(lv[j])
                self._step(ag, t0, dt, gap, v_lead)
            now = []
            for ag in self.agents:
                x, y, yw, v, pr = self._pose(ag, t0 + dt)
                if pr > 0:
                    ag.rows.append((t0 + dt, x, y, yw, v))
                    now.append((ag.veh, x, y, yw, v))
            out.append(now)
        return out

    def _step(self, ag: _Agent, t0: float, dt: float, gap: float, v_lead: float) -> None:
        """One sub-step of an agent from scenario time t0 behind a leader ``gap`` [m] ahead (inf: none)."""
        tc = self.cfg.traffic
        u = t0 - ag.tau

        def idm(v: float, v_des: float, g: float) -> float:
            a, b = tc.agent_accel_mps2, tc.agent_decel_mps2
            return idm_acceleration(v, v_des, g, v_lead, a, b, tc.agent_time_gap_s, tc.agent_min_gap_m)

        v_rep = float(predict(ag.veh, np.array([u + dt]), u + dt, "log")[0, 3])
        v = float(predict(ag.veh, np.array([u]), u, "log")[0, 3]) if ag.v is None else ag.v
        pull = idm(v, v_rep, gap) - idm(v, v_rep, math.inf) if math.isfinite(gap) else 0.0  # <= 0
        if ag.v is None:  # replaying: its recorded acceleration, less the leader's pull once that matters
            if pull > -REACT_MPS2:
                return
            acc = (v_rep - v) / dt + pull
        else:  # held back or recovering: the model towards its replay's speed
            acc = idm(v, v_rep, gap)
        v_new = min(max(v + max(acc, -EMERGENCY_DECEL_MPS2) * dt, 0.0), v_rep)
        if ag.v is not None and pull > -REACT_MPS2 and v_new >= v_rep - SYNC_MPS:
            ag.v = None  # recovered: it replays again, as late as it now is
            return
        s_new = float(ag.arc(u)) + 0.5 * (v + v_new) * dt
        ag.tau = max(ag.tau, t0 + dt - ag.time_at(s_new, u, u + dt))
        ag.v = v_new

    def driven(self) -> list[Vehicle]:
        """Every agent with the track it drove (its recording where it drove fewer than two samples)."""
        out = []
        for ag in self.agents:
            if len(ag.rows) < 2:
                out.append(ag.veh)
                continue
            r = np.array(ag.rows)
            odo = Odometry(r[:, 0], r[:, 1], r[:, 2], np.unwrap(r[:, 3]), np.maximum(r[:, 4], 0.0))
            out.append(replace(ag.veh, track=odo))
        return out


def _shifted(track: Odometry, tau: float) -> Odometry:
    return replace(track, t=track.t + tau)
