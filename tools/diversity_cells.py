"""How many diversity cells pruning's round-robin goes over: for each step of one paper-scale cycle on the
bench's curvy road (the expert weights, planned eagerly on DEVICE), the winners that enter the pool, the
distinct diversity cells among them and the most winners one cell holds. Few cells holding many winners each
mean many rounds: the order by (rank, value) needs its sort whatever the step's size.
Usage: python tools/diversity_cells.py [STATES (4096)] [DEVICE (cpu)]"""

import sys

import numpy as np
import warp as wp

from drive_irl.benchmarks.bench import _start
from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
from drive_irl.kernels import upload
from drive_irl.layout import K
from drive_irl.planner_warp.planner import Planner
from drive_irl.planner_warp.warp_init import init_warp
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize


def main(states: int = 4096, device: str = "cpu") -> None:
    init_warp()
    theta = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    sc = make("curvy", 5, length_m=600.0)
    cfg = Config(PlannerConfig(budget=states, actions_lon=8, actions_lat=8))
    pl = Planner(cfg, rasterize(sc), sc.stop_lines, device)
    pl.set_inputs(_start(sc), theta, 10.0, 0, sc.demonstrations[0].odometry)
    per = max(K, pl.n_odo * pl.n_veh)
    wp.launch(
        upload.load_inputs,
        dim=pl.B * per,
        device=device,
        inputs=[pl.packed, pl.n_odo, pl.n_veh, per, pl.params],
        outputs=[pl.nodes, pl.inp],
    )
    last = pl.n_div - 1
    for t in range(pl.H):
        pool = min(pl.step_candidates(t), pl.pool)
        for name, op in pl.step_ops(t):
            op()
            if name == "sort_by_cell":
                keys = pl.keys_i.numpy()[:pool]
                keys = keys[(keys & last) != last]
                _, per_cell = np.unique(keys, return_counts=True)
                print(
                    f"step {t}: {len(keys)} winners in the pool, {len(per_cell)} diversity cells, "
                    f"at most {per_cell.max() if len(per_cell) else 0} in one (budget {states})"
                )


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 4096, sys.argv[2] if len(sys.argv) > 2 else "cpu")
