"""Closed-loop drives among recorded traffic with the other vehicles replayed (``[traffic] agents = "log"``) and
reacting (``"idm"``), side by side (figures in docs/results.md).

From every EVERY-th demonstration of each scenario, ``drive-irl plan``'s loop drives CYCLES cycles with the expert
weights on the demo's CPU planner (configs/demo.toml), once per agent model, and prints per model: drives,
cycles, cycles with a vehicle collision, fallbacks, vehicles held back, the largest delay, the ego's mean speed
and (idm) the host time of moving the vehicles.

Usage: python tools/agents_check.py SCENARIO.json... [--every 8] [--cycles 25] [--device cpu]"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from drive_irl.config import configs_dir, load_config, load_weights
from drive_irl.planner_warp.mpc import drive_closed_loop, summarize
from drive_irl.planner_warp.planner import Planner
from drive_irl.world.maps import RoadMap
from drive_irl.world.scenario import read_scenario


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("scenarios", nargs="+")
    ap.add_argument("--every", type=int, default=8)
    ap.add_argument("--cycles", type=int, default=25)
    ap.add_argument("--device", default="cpu")
    a = ap.parse_args()
    base = load_config(configs_dir() / "demo.toml")
    weights = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    for path in a.scenarios:
        sc = read_scenario(path)
        fmap = None
        rows = {"log": [], "idm": []}
        for dm in sc.demonstrations[:: a.every]:
            one = replace(sc, demonstrations=(dm, *(d for d in sc.demonstrations if d.id != dm.id)))
            fmap = fmap or RoadMap(one, base.features)
            for model in rows:
                cfg = replace(base, traffic=replace(base.traffic, agents=model, ignore_followers=False))
                planner = Planner(cfg, fmap, one.stop_lines, a.device)
                res = drive_closed_loop(one, fmap, cfg, weights, planner, cycles=a.cycles)
                rows[model].append(summarize(res, cfg, a.device))
                s = rows[model][-1]
                print(
                    f"{sc.id} {dm.id} {model}: {s['cycles']} cycles, {s['vehicle_collision_cycles']} collision cycles, "
                    f"{s['fallback_cycles']} fallbacks, mean speed {s.get('mean_speed_mps', 0.0):.2f} m/s, "
                    f"{s.get('agents_held_back', 0)} held back",
                    flush=True,
                )
        for model, ss in rows.items():
            print(
                f"== {sc.id} agents = {model}: {len(ss)} drives, {sum(s['cycles'] for s in ss)} cycles, "
                f"{sum(s['vehicle_collision_cycles'] for s in ss)} collision cycles, "
                f"{sum(s['fallback_cycles'] for s in ss)} fallbacks, "
                f"{sum(s.get('agents_held_back', 0) for s in ss)} vehicles held back "
                f"(at most {max((s.get('max_agent_delay_s', 0.0) for s in ss), default=0.0):.2f} s), "
                f"ego's mean speed {np.mean([s.get('mean_speed_mps', 0.0) for s in ss]):.2f} m/s"
                + (
                    f", moving them {np.median([s['median_agents_ms'] for s in ss]):.1f} ms a cycle (median)"
                    if model == "idm"
                    else ""
                )
            )


if __name__ == "__main__":
    main()
