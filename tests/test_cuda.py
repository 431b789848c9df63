"""CPU vs CUDA: the same policy set (runs only where a CUDA device exists)."""

import numpy as np
import pytest

from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
from drive_irl.planner_warp.planner import Planner
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize

from .conftest import CUDA_DEVICES
from .test_planner import assert_same_policy_set

pytestmark = [pytest.mark.cuda, pytest.mark.skipif(not CUDA_DEVICES, reason="no CUDA device")]


@pytest.mark.parametrize("budget, actions, min_share", [(256, (4, 4), 0.95), (4096, (8, 8), 0.9)])
def test_cpu_and_cuda_give_the_same_policy_set(budget, actions, min_share):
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
        # path integrals agree within 1 % (documented tolerance, docs/reliability.md). Warped strata crowd
        # candidates near steady driving, so near-ties in pruning swap more leaves at 4,096 x 64 (shares down
        # to 0.947 on an H100 with an intermediate warp, benchmarks/cuda_match_check.py); the value
        # distribution still agrees.
        assert_same_policy_set(b, a, min_share=min_share, rtol=1e-2, atol=2e-3)
        assert np.isclose(a.value[a.selected], b.value[b.selected], rtol=1e-3)
        q = np.linspace(0.0, 1.0, 11)
        np.testing.assert_allclose(np.quantile(b.value, q), np.quantile(a.value, q), rtol=1e-2, atol=1e-3)
