"""CPU vs CUDA policy-set agreement per action warp (the numbers behind tests/test_cuda.py's tolerance).

Usage (on a machine with CUDA): python benchmarks/cuda_match_check.py"""

from __future__ import annotations

import numpy as np

from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
from drive_irl.planner_warp.planner import Planner
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize


def share(a, b, rtol=1e-2, atol=2e-3) -> float:
    sa = np.stack([a.nodes[k][-1, : a.n] for k in ("x", "y", "yaw", "v")], axis=1)
    sb = np.stack([b.nodes[k][-1, : b.n] for k in ("x", "y", "yaw", "v")], axis=1)
    d = np.abs(sa[:, None, :] - sb[None, :, :]).max(axis=2)
    j = d.argmin(axis=1)
    ok = d[np.arange(len(j)), j] < 2e-3
    ok &= np.all(np.abs(a.features - b.features[j]) <= atol + rtol * np.abs(b.features[j]), axis=1)
    return float(ok.mean())


def main() -> None:
    sc = make("curvy", 3, length_m=400.0)
    fmap = rasterize(sc)
    w = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    demo = sc.demonstrations[0]
    for warp in (1, 3):
        for budget, act in ((256, (4, 4)), (4096, (8, 8))):
            cfg = Config(
                PlannerConfig(
                    budget=budget, actions_lon=act[0], actions_lat=act[1], action_warp_lon=warp, action_warp_lat=warp
                )
            )
            cpu, gpu = Planner(cfg, fmap, sc.stop_lines, "cpu"), Planner(cfg, fmap, sc.stop_lines, "cuda:0")
            for c, t in enumerate((2.0, 10.0, 20.0)):
                s = demo.odometry.at(t)
                st = {k: float(s[k][0]) for k in ("x", "y", "yaw", "v", "a", "delta")}
                a = cpu.plan(st, w, t0=t, cycle=c, odometry=demo.odometry)
                b = gpu.plan(st, w, t0=t, cycle=c, odometry=demo.odometry)
                print(
                    f"warp {warp} {budget}x{act[0] * act[1]} t={t}: n {a.n}/{b.n}, share {share(b, a):.3f}, "
                    f"selected value {a.value[a.selected]:.5f} / {b.value[b.selected]:.5f}, "
                    f"counts equal {bool(np.array_equal(a.counts, b.counts))}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
