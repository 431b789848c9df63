"""Find the cycles of a closed-loop drive that fell back to braking, and why.

Drives a scenario (`drive-irl scenario make urban --out urban.json`) with the expert weights, as `drive-irl plan`
does, and writes for every fallback cycle its start state, scenario time, the states kept per layer and the
unlabelled successors per step, so the cycle can be replayed alone (`Planner.plan(start, weights, t0, cycle)`).

Usage: python tools/fallback_probe.py SCENARIO.json DEVICE OUT.json [PLANNER.toml]"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from drive_irl.config import configs_dir, load_config, load_weights
from drive_irl.planner_warp.mpc import drive_closed_loop
from drive_irl.planner_warp.planner import Planner
from drive_irl.world.maps import RoadMap
from drive_irl.world.scenario import read_scenario


def main() -> None:
    path, device, out = Path(sys.argv[1]), sys.argv[2], Path(sys.argv[3])
    cfg = load_config(Path(sys.argv[4]) if len(sys.argv) > 4 else configs_dir() / "planner.toml")
    sc = read_scenario(path)
    fmap = RoadMap(sc, cfg.features)
    planner = Planner(cfg, fmap, sc.stop_lines, device)
    w = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    found = []
    plan = planner.plan

    def probe(start, weights, t0=0.0, cycle=0, **kw):
        ps = plan(start, weights, t0=t0, cycle=cycle, **kw)
        if ps.fallback:
            found.append(
                {
                    "cycle": cycle,
                    "t0": t0,
                    "start": {k: float(v) for k, v in start.items()},
                    "counts": ps.counts.tolist(),
                    "valid_candidates": ps.valid_candidates.tolist(),
                    "candidates": ps.candidates.tolist(),
                }
            )
            print(json.dumps(found[-1]), flush=True)
        return ps

    planner.plan = probe
    res = drive_closed_loop(sc, fmap, cfg, w, planner)
    out.write_text(
        json.dumps(
            {
                "scenario": str(path),
                "device": device,
                "cycles": len(res.cycles),
                "fallbacks": found,
                "per_cycle": res.cycles,
            },
            indent=1,
        )
    )
    print(f"{path} on {device}: {len(res.cycles)} cycles, {len(found)} fallbacks; wrote {out}")


if __name__ == "__main__":
    main()
