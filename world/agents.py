"""Reactive other vehicles for closed-loop drives (`plan`, `evaluate --closed-loop`; ``[traffic] agents = "idm"``).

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
from .traffic import TrafficInputs, VehicleIndex, idm_acceleration, predict, traffic_inputs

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
        self.index = VehicleIndex([ag.veh for ag in self.agents], cfg.planner.horizon_s)
        self.hl = np.array([0.5 * ag.veh.length_m for ag in self.agents])
        self.hw = np.array([0.5 * ag.veh.width_m for ag in self.agents])

    def _poses(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(n, 5) x, y, yaw, v, presence of every agent at scenario time t (its recording at t - delay; the speed
        its own where it does not replay), and the (n,) delays."""
        tau = np.array([ag.tau for ag in self.agents])
        pr = self.index.predict_log(np.arange(len(self.agents)), (t - tau)[:, None])[:, 0]
        for i, ag in enumerate(self.agents):
            if ag.v is not None:
                pr[i, 3] = ag.v
        return pr, tau

    def _leaders(self, pr: np.ndarray, tau: np.ndarray, ego: tuple[float, float, float, float]):
        """Per agent: the bumper-to-bumper gap [m] to the nearest leader on its path (the ego, or an agent held
        back more than itself; inf for none) and that leader's speed along the agent's heading."""
        c = self.cfg.vehicle
        here = pr[:, 4] > 0
        x, y, yaw, v = pr[:, 0], pr[:, 1], pr[:, 2], pr[:, 3]
        cy, sy = np.cos(yaw), np.sin(yaw)

        def on_path(rx, ry, lead_hl, lead_hw, ok):
            along, lat = rx * cy + ry * sy, -rx * sy + ry * cy
            ok = ok & (along > 0) & (along < LOOK_AHEAD_M) & (np.abs(lat) < self.hw + lead_hw + LATERAL_SLACK_M)
            return np.where(ok, along - self.hl - lead_hl, np.inf)

        ex, ey, eyaw, ev = ego
        gap = on_path(ex - x, ey - y, 0.5 * c.length_m, 0.5 * c.width_m, here)
        v_lead = ev * np.cos(eyaw - yaw)
        for j in np.flatnonzero(here & (tau > 0.0)):  # the agents held back, a few
            g = on_path(x[j] - x, y[j] - y, self.hl[j], self.hw[j], here & (tau[j] > tau + 1e-9))
            nearer = g < gap
            gap = np.where(nearer, g, gap)
            v_lead = np.where(nearer, v[j] * np.cos(yaw[j] - yaw), v_lead)
        return gap, v_lead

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

    def inputs(self, ego: dict, t_now: float) -> TrafficInputs:
        """The planner's vehicle inputs for a cycle from ``ego`` at scenario time ``t_now``
        (:func:`~.traffic.traffic_inputs` of :meth:`vehicles`; through the index while no agent is disturbed)."""
        if all(ag.tau == 0.0 and ag.v is None for ag in self.agents):
            return traffic_inputs(self.index.vehicles, ego, t_now, self.cfg, index=self.index)
        return traffic_inputs(self.vehicles(t_now), ego, t_now, self.cfg)

    def advance(self, t_now: float, ego: dict[str, np.ndarray]) -> list[list[tuple]]:
        """Drive every agent from scenario time ``t_now`` along with the ego's executed sub-step states ``ego``
        (times from t_now, index 0 then): each step reacts to the ego and the agents at its start. Returns, per
        sample time after index 0, the (vehicle, x, y, yaw, v) of the agents in the scene, as
        :func:`~.traffic.poses_at` gives them."""
        if not self.agents:
            return [[] for _ in range(len(ego["t"]) - 1)]
        pr, tau = self._poses(t_now)
        for ag, p in zip(self.agents, pr, strict=True):  # where each agent starts the drive
            if not ag.rows and p[4] > 0:
                ag.rows.append((t_now, *(float(q) for q in p[:4])))
        out = []
        times = [t_now + float(q) for q in ego["t"]]
        for k in range(1, len(times)):
            t0, dt = times[k - 1], times[k] - times[k - 1]
            gap, v_lead = self._leaders(pr, tau, tuple(float(ego[q][k - 1]) for q in ("x", "y", "yaw", "v")))
            for i in np.flatnonzero(
                (pr[:, 4] > 0) & (np.isfinite(gap) | np.array([a.v is not None for a in self.agents]))
            ):
                self._step(self.agents[i], t0, dt, float(gap[i]), float(v_lead[i]))
            pr, tau = self._poses(times[k])  # the next step's start
            now = []
            for ag, p in zip(self.agents, pr.tolist(), strict=True):
                if p[4] > 0:
                    ag.rows.append((times[k], *p[:4]))
                    now.append((ag.veh, *p[:4]))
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
