"""One planning cycle of 65,536 x 64 on the curvy road (eager launches, twice), for a profiler to pick the
expansion's launches from: ncu --kernel-name regex:expand --launch-skip 14 --launch-count 1 python
tools/expand_profile.py. LINEINFO=1 compiles with line information (the profiler's source view)."""

import os

import warp as wp

from drive_irl.benchmarks.bench import _start
from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
from drive_irl.planner_warp.planner import Planner
from drive_irl.planner_warp.warp_init import init_warp
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize

if os.environ.get("LINEINFO") == "1":
    wp.config.lineinfo = True
init_warp()
sc = make("curvy", 5, length_m=600.0)
theta = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
cfg = Config(PlannerConfig(budget=int(os.environ.get("STATES", "65536")), actions_lon=8, actions_lat=8))
pl = Planner(cfg, rasterize(sc), sc.stop_lines, "cuda:0")
pl.use_graph = False
pl.set_inputs(_start(sc), theta, 10.0, 0, sc.demonstrations[0].odometry)
for _ in range(2):
    pl.run_cycle()
    wp.synchronize()
print("kernel cache:", wp.config.kernel_cache_dir)
