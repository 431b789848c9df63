"""CPU vs CUDA: the same policy set (runs only where a CUDA device exists)."""

import numpy as np
import pytest

from planner_warp.config import Config, PlannerConfig, configs_dir, load_weights
from planner_warp.generators import make
from planner_warp.maps import rasterize
from planner_warp.planner import Planner

from .conftest import CUDA_DEVICES
from .test_planner import assert_same_policy_set

pytestmark = [pytest.mark.cuda, pytest.mark.skipif(not CUDA_DEVICES, reason="no CUDA device")]


@pytest.mark.parametrize("budget, actions", [(256, (4, 4)), (4096, (8, 8))])
def test_cpu_and_cuda_give_the_same_policy_set(budget, actions):
    sc = make("curvy", 3, length_m=400.0)
    fmap = rasterize(sc)
    cfg = Config(PlannerConfig(budget=budget, actions_lon=actions[0], actions_lat=actions[1]))
    w = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    demo = sc.demonstrations[0]
    cpu = Planner(cfg, fmap, sc.stop_lines, "cpu")
    gpu = Planner(cfg, fmap, sc.stop_lines, CUDA_DEVICES[0])
    assert gpu.use_graph
    for c, t in enumerate((2.0, 10.0, 20.0)):
        s = demo.odometry.at(t)
        start = {k: float(s[k][0]) for k in ("x", "y", "yaw", "v", "a", "delta")}
        a = cpu.plan(start, w, t0=t, cycle=c, odometry=demo.odometry)
        b = gpu.plan(start, w, t0=t, cycle=c, odometry=demo.odometry)  # graph replay after the first cycle
        # CUDA and CPU round transcendental functions differently: leaves are matched by end state, and their
        # path integrals agree within 1 % (documented tolerance, docs/reliability.md).
        assert_same_policy_set(b, a, min_share=0.95, rtol=1e-2, atol=2e-3)
        assert np.isclose(a.value[a.selected], b.value[b.selected], rtol=1e-3)
