"""Where a planning cycle's time goes on CUDA: each operation of one expansion step captured R times into its own
CUDA graph and replayed, so every figure is the in-graph cost of one operation (launch gaps included).

Usage: python benchmarks/profile_ops.py [--sizes 4096x64,1024x16] [--out ops.json]"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import warp as wp

from drive_irl.benchmarks.bench import _start, split_actions
from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
from drive_irl.kernels import planner as kp
from drive_irl.planner_warp.planner import Planner
from drive_irl.planner_warp.warp_init import init_warp
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize


def graph_time(fn, dev, reps: int = 20, replays: int = 30) -> float:
    """Median microseconds of one fn() inside a graph of `reps` back-to-back copies."""
    fn()
    wp.synchronize_device(dev)
    with wp.ScopedCapture(device=dev) as cap:
        for _ in range(reps):
            fn()
    ts = []
    for _ in range(replays):
        t0 = time.perf_counter()
        wp.capture_launch(cap.graph)
        wp.synchronize_device(dev)
        ts.append((time.perf_counter() - t0) / reps * 1e6)
    return float(np.median(ts))


def profile(n: int, a: int, dev) -> dict:
    lon, lat = split_actions(a)
    cfg = Config(PlannerConfig(budget=n, actions_lon=lon, actions_lat=lat))
    sc = make("curvy", 5, length_m=600.0)
    pl = Planner(cfg, rasterize(sc), sc.stop_lines, str(dev))
    theta = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    pl.set_inputs(_start(sc), theta, 10.0, 0, sc.demonstrations[0].odometry)
    pl.use_graph = False
    pl.run_cycle()
    counts = pl.nodes.count.numpy()
    mid = next((t for t in range(cfg.planner.horizon_steps) if counts[t] == n), cfg.planner.horizon_steps - 1)
    m, pool = pl.M, min(pl.M, pl.pool)
    r = {"states": n, "actions": a, "candidates": m, "pool": pool}
    ops = {
        "empty_kernel": lambda: wp.launch(kp.zero_int, dim=1, inputs=[pl.n_win], device=dev),
        "expand": lambda: pl.launch_expand(mid),
        "prune_total": lambda: pl.launch_prune(mid),
        "sort_float_candidates": lambda: wp.utils.radix_sort_pairs(pl.keys_f, pl.win_order, m),
        "sort_int_candidates": lambda: wp.utils.radix_sort_pairs(pl.keys_i, pl.order2, m),
        "sort_int_candidates_16bit": lambda: wp.utils.radix_sort_pairs(pl.keys_i, pl.order2, m, 0, 16),
        "sort_int_pool": lambda: wp.utils.radix_sort_pairs(pl.keys_i, pl.order2, pool),
        "sort_int_pool_16bit": lambda: wp.utils.radix_sort_pairs(pl.keys_i, pl.order2, pool, 0, 16),
        "scan_candidates": lambda: wp.utils.array_scan(pl.c_label, pl.c_slot, inclusive=True),
        "insert_cells": lambda: (
            wp.launch(
                kp.insert_cells,
                dim=m,
                device=dev,
                inputs=[
                    pl.cand["x"],
                    pl.cand["y"],
                    pl.cand["yaw"],
                    pl.cand["v"],
                    pl.c_value,
                    pl.c_label,
                    pl.params,
                    pl.table_keys,
                    pl.table_best,
                    pl.c_slot,
                    pl.n_valid,
                    mid,
                    pl.n_win,
                ],
            ),
            wp.launch(kp.clear_cells, dim=m, device=dev, inputs=[pl.c_label, pl.c_slot, pl.table_keys, pl.table_best]),
        ),
    }
    for k, fn in ops.items():
        r[k + "_us"] = graph_time(fn, dev)
    pl.use_graph = True
    pl.set_inputs(_start(sc), theta, 10.0, 0, sc.demonstrations[0].odometry)
    r["cycle_graph_us"] = graph_time(pl._launch_cycle, dev, reps=5)
    print(json.dumps(r), flush=True)
    return r


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="4096x64,1024x16,65536x64")
    ap.add_argument("--out", default="ops.json")
    args = ap.parse_args()
    init_warp()
    dev = wp.get_device("cuda:0")
    res = {
        "device_name": dev.name,
        "warp_version": wp.config.version,
        "sizes": [profile(*(int(v) for v in s.split("x")), dev) for s in args.sizes.split(",")],
    }
    with open(args.out, "w") as f:
        json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
