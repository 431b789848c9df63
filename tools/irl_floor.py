"""Two checks of how far the demo's IRL figures could go (figures in docs/results.md).

1. The constant-velocity floor: on each demo test segment, the time-averaged distance over the 4 s horizon
   between the human odometry and a straight-line extrapolation at the current speed and heading.
2. A hand search around learned weights in real test drives: scale acceleration_lon and velocity_deviation of a
   weights file and evaluate on the straight test segment (CPU planner of the demo, every second cycle).

Usage: python tools/irl_floor.py [WEIGHTS.toml]   (e.g. demo_out/straight/weights_irl_random.toml)"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np

from drive_irl.config import Weights, configs_dir, load_config, load_driver_style, load_weights
from drive_irl.experiments.runs import DemoSettings, segments
from drive_irl.irl.evaluate import evaluate, summarize
from drive_irl.layout import FEATURE_NAMES


def main() -> None:
    st = DemoSettings()
    style = load_driver_style(configs_dir() / "drivers" / "calm.toml")
    segs = segments(st, (style,))
    for kind in ("straight", "curvy"):
        od = segs[kind][1].demonstrations[0].odometry
        res = []
        for t in od.t[0] + 0.2 * np.arange(150):
            s0, taus = od.at(t), np.linspace(0.05, 4.0, 80)
            o = od.at(t + taus)
            x = s0["x"][0] + s0["v"][0] * np.cos(s0["yaw"][0]) * taus
            y = s0["y"][0] + s0["v"][0] * np.sin(s0["yaw"][0]) * taus
            res.append(np.mean(np.hypot(x - o["x"], y - o["y"])))
        print(f"{kind}: constant-velocity extrapolation {np.mean(res):.3f} m from the test odometry")
    if len(sys.argv) < 2:
        return
    th = load_weights(Path(sys.argv[1])).as_array()
    ws = {"learned": Weights.from_array(th)}
    for al, vd in itertools.product((3.0, 10.0, 30.0), (1.0, 0.0)):
        t = th.copy()
        t[FEATURE_NAMES.index("acceleration_lon")] *= al
        t[FEATURE_NAMES.index("velocity_deviation")] *= vd
        ws[f"acceleration_lon x{al:g}, velocity_deviation x{vd:g}"] = Weights.from_array(t)
    res = evaluate(
        [(segs["straight"][1], None)],
        load_config(configs_dir() / "demo.toml"),
        ws,
        None,
        "cpu",
        stride=2,
        max_cycles=60,
    )
    for k, r in summarize(res, {})["reward_functions"].items():
        print(f"straight test drive, {k}: {r['mean_optimal_distance']:.3f} m over {r['cycles']} cycles")


if __name__ == "__main__":
    main()
