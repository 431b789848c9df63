"""Error profile of one reward's test drive on a demo test segment (how far its plans part from the human
along and across the road): at every second of the first 60 playback cycles the optimal policy is integrated over the
horizon and compared with the human odometry along and across the road.

Usage: python tools/steady_drive_check.py straight|curvy WEIGHTS.toml|name=value,... [PLANNER.toml]
e.g. python tools/steady_drive_check.py straight \\
  acceleration_lon=1,jerk_lon=0.3,acceleration_lat=0.3,jerk_lat=0.1,direction=30,end_direction=10 cfg.toml"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from drive_irl.config import configs_dir, load_config, load_driver_style, load_weights
from drive_irl.experiments.runs import DemoSettings, segments
from drive_irl.irl.record import Playback
from drive_irl.layout import FEATURE_NAMES
from drive_irl.planner_warp.mpc import execute


def parse_weights(arg: str) -> np.ndarray:
    if arg.endswith(".toml"):
        return load_weights(Path(arg)).as_array()
    th = np.zeros(len(FEATURE_NAMES))
    for kv in arg.split(","):
        k, v = kv.split("=")
        th[FEATURE_NAMES.index(k)] = float(v)
    return th


def main() -> None:
    kind, th = sys.argv[1], parse_weights(sys.argv[2])
    cfg = load_config(Path(sys.argv[3]) if len(sys.argv) > 3 else configs_dir() / "demo.toml")
    style = load_driver_style(configs_dir() / "drivers" / "calm.toml")
    sc = segments(DemoSettings(), (style,))[kind][1]
    d = sc.demonstrations[0]
    pb = Playback(sc, cfg, "cpu")
    horizon = cfg.planner.horizon_s
    lon, lat, sel, best = [], [], [], []
    for c in range(0, 60, 2):
        t = d.odometry.t[0] + c * cfg.planner.period_s
        ps, s0 = pb.cycle(d, t, c, th, trajectories=True)
        tr = execute(ps, s0, horizon, cfg)
        od = d.odometry.at(t + tr["t"])
        dx, dy = tr["x"] - od["x"], tr["y"] - od["y"]
        cy, sy = np.cos(od["yaw"]), np.sin(od["yaw"])
        lon.append(dx * cy + dy * sy)
        lat.append(-dx * sy + dy * cy)
        sel.append(ps.distance[ps.selected] / horizon)
        best.append(ps.distance.min() / horizon)
    lon, lat = np.abs(np.array(lon)), np.abs(np.array(lat))
    print(
        f"{kind}: optimal policy {np.mean(sel):.3f} m from the human (closest policy in the set "
        f"{np.mean(best):.3f} m), {len(sel)} cycles"
    )
    for k in range(0, lon.shape[1], lon.shape[1] // 4):
        print(f"  tau {tr['t'][k]:.2f} s: |along| {lon[:, k].mean():.3f} m, |across| {lat[:, k].mean():.3f} m")


if __name__ == "__main__":
    main()
