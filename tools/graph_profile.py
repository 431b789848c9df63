"""The paper-scale cycles' in-graph profile (drive-irl bench's graph_profile and graph_floor) without the rest of
the bench: each launch's time within one CUDA-graph replay, summed over the steps, and what the graph costs
before any work (empty launches, CUB's sorts alone). Usage: python tools/graph_profile.py OUT.json [SIZES]
(SIZES: STATESxACTIONS,..., default 4096x64,65536x64)."""

import json
import sys

import warp as wp

from drive_irl.benchmarks.bench import _bench_size, _start, parse_sizes
from drive_irl.config import configs_dir, load_weights
from drive_irl.planner_warp.warp_init import init_warp
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize

init_warp()
dev = wp.get_device("cuda:0")
sc = make("curvy", 5, length_m=600.0)
fmap = rasterize(sc)
theta = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
out = {"device_name": dev.name, "warp_version": wp.config.version, "sizes": []}
for n, a in parse_sizes(sys.argv[2] if len(sys.argv) > 2 else "4096x64,65536x64"):
    r = _bench_size(n, a, dev, fmap, sc, theta, sc.demonstrations[0].odometry, _start(sc), 20, print)
    keep = ("states", "actions", "kept_per_layer", "expand", "cycle_graph", "graph_profile", "graph_floor")
    out["sizes"].append({k: r[k] for k in keep if k in r})
    gp, fl = r["graph_profile"], r["graph_floor"]
    print(f"{n} x {a}: graph {r['cycle_graph']['median_ms']:.3f} ms, with events {gp['total_ms']:.3f} ms")
    for name, ms in sorted(gp["ops_ms"].items(), key=lambda kv: -kv[1]):
        print(f"  {name:<20} {ms:.3f} ms")
    print("  steps", " ".join(f"{x:.3f}" for x in gp["step_ms"]))
    print("  floor", json.dumps(fl))
json.dump(out, open(sys.argv[1], "w"), indent=1)
