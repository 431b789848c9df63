"""The stop lines the other recorded cars imply (world/signals.py) as one cycle is given them, in playback and
in closed-loop evaluation: for its direction of travel within the horizon's reach, less those it can no longer
stop before."""

from __future__ import annotations

import numpy as np

from drive_irl.config import Config
from drive_irl.world.signals import SignalEvidence

from .reference.expansion import stop_bound


def cycle_stop_lines(ev: SignalEvidence, own: str, start: dict, t: float, cfg: Config) -> np.ndarray:
    """The inferred stop lines a playback cycle of car ``own`` from ``start`` at t is given: those for its
    direction of travel within the horizon's reach, less the ones it drives through (:func:`stoppable`), the
    nearest ``[traffic] max_stop_lines``."""
    h = cfg.planner.horizon_s
    reach = float(start["v"]) * h + 0.5 * cfg.vehicle.accel_max_mps2 * h * h + 10.0
    pose = (float(start["x"]), float(start["y"]), float(start["yaw"]))
    return stoppable(ev.lines(own, t, t + h, pose, reach), start, t, cfg)[: cfg.traffic.max_stop_lines]


def stoppable(lines: np.ndarray, start: dict, t: float, cfg: Config) -> np.ndarray:
    """The inferred stop lines (rows of :meth:`SignalEvidence.lines`) less those red at t that a car in state
    ``start`` can no longer stop before (the kernels' stopping bound): it drives through such a line, as at a
    yellow light, where the planner would otherwise find no valid policy."""
    if not len(lines):
        return lines
    vc = cfg.vehicle
    dist, _ = stop_bound(np.float32(start["v"]), np.float32(start["a"]), vc.decel_max_mps2, vc.jerk_max_mps3)
    along = (float(start["x"]) - lines[:, 0]) * lines[:, 2] + (float(start["y"]) - lines[:, 1]) * lines[:, 3]
    ahead = np.cos(float(start["yaw"])) * lines[:, 2] + np.sin(float(start["yaw"])) * lines[:, 3]
    red = (lines[:, 5] <= t) & (t <= lines[:, 6])
    return lines[~(red & (float(dist) * ahead > -along))]
