"""CPU vs CUDA policy sets of one curvy scenario, per cycle: the share of CUDA's leaves with a CPU twin, and per
layer the share of kept states with a twin (where pruning parts them); then the same for the CPU against itself
from a start moved by a rounding-sized step, which parts them as much.
Usage: python tools/cuda_match_check.py [BUDGET [ACTIONS [T0 ...]]]   (default 4096 8 2 10 20)"""

import sys

from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
from drive_irl.planner_warp.compare import layer_shares, twin_share
from drive_irl.planner_warp.planner import Planner
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize


def main():
    budget = int(sys.argv[1]) if len(sys.argv) > 1 else 4096
    act = int(sys.argv[2]) if len(sys.argv) > 2 else 8
    times = [float(x) for x in sys.argv[3:]] or [2.0, 10.0, 20.0]
    sc = make("curvy", 3, length_m=400.0)
    fmap = rasterize(sc)
    cfg = Config(PlannerConfig(budget=budget, actions_lon=act, actions_lat=act))
    w = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    demo = sc.demonstrations[0]
    cpu = Planner(cfg, fmap, sc.stop_lines, "cpu")
    gpu = Planner(cfg, fmap, sc.stop_lines, "cuda:0") if "cuda:0" in _devices() else None
    for c, t in enumerate(times):
        s = demo.odometry.at(t)
        start = {k: float(s[k][0]) for k in ("x", "y", "yaw", "v", "a", "delta")}
        kw = dict(weights=w, t0=t, cycle=c, odometry=demo.odometry)
        a = cpu.plan(start, **kw)
        others = [("cuda", gpu.plan(start, **kw))] if gpu else []
        for key, eps in (("x", 1e-4), ("v", 1e-5), ("yaw", 1e-6)):
            moved = dict(start, **{key: start[key] + eps})
            others.append((f"cpu, {key} + {eps:g}", cpu.plan(moved, **kw)))
        for name, b in others:
            shares = " ".join(f"{x:.3f}" for x in layer_shares(b, a))
            d_sel = abs(b.value[b.selected] / a.value[a.selected] - 1)
            print(
                f"t0 {t:g} s, {name}: leaves with a twin {twin_share(b, a, 1e-2, 2e-3):.3f}; per layer {shares}; "
                f"best value differs by {d_sel:.1%}",
                flush=True,
            )


def _devices():
    import warp as wp

    return [str(d) for d in wp.get_devices()]


if __name__ == "__main__":
    main()
