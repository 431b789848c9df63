"""CPU vs CUDA: the same policy set (runs only where a CUDA device exists)."""

import numpy as np
import pytest

from drive_irl.benchmarks import memory
from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
from drive_irl.planner_warp.compare import layer_shares
from drive_irl.planner_warp.planner import Planner
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize

from .conftest import CUDA_DEVICES
from .test_planner import assert_same_policy_set

pytestmark = [pytest.mark.cuda, pytest.mark.skipif(not CUDA_DEVICES, reason="no CUDA device")]
EXPERT = load_weights(configs_dir() / "weights" / "expert.toml").as_array()


def cycles(budget, actions):
    """CPU and CUDA planners of one curvy scenario and the three start states the tests plan from."""
    sc = make("curvy", 3, length_m=400.0)
    fmap = rasterize(sc)
    cfg = Config(PlannerConfig(budget=budget, actions_lon=actions, actions_lat=actions))
    demo = sc.demonstrations[0]
    cpu = Planner(cfg, fmap, sc.stop_lines, "cpu")
    gpu = Planner(cfg, fmap, sc.stop_lines, CUDA_DEVICES[0])
    assert gpu.use_graph
    for c, t in enumerate((2.0, 10.0, 20.0)):
        s = demo.odometry.at(t)
        start = {k: float(s[k][0]) for k in ("x", "y", "yaw", "v", "a", "delta")}
        yield cpu, gpu, dict(start=start, weights=EXPERT, t0=t, cycle=c, odometry=demo.odometry)


def test_cpu_and_cuda_give_the_same_policy_set():
    # CUDA and CPU round transcendental functions differently: leaves are matched by end state, and their path
    # integrals agree within 1 % (documented tolerance, docs/reliability.md).
    for cpu, gpu, kw in cycles(256, 4):
        a, b = cpu.plan(**kw), gpu.plan(**kw)  # graph replay after the first cycle
        assert_same_policy_set(b, a, min_share=0.95, rtol=1e-2, atol=2e-3)
        assert np.isclose(a.value[a.selected], b.value[b.selected], rtol=1e-3)


def test_paper_scale_cycle_on_cuda_repeats_itself_and_agrees_with_the_cpu_until_pruning_parts_them():
    # At 4,096 x 64 a rounding difference that moves one state across a cell border changes its subtree (a start
    # moved by 1e-5 m/s does the same on one device: docs/reliability.md), so the leaves of CPU and CUDA may
    # differ; the first layers, the counts and the graph-replayed repeat must not.
    for cpu, gpu, kw in cycles(4096, 8):
        a, b, b2 = cpu.plan(**kw), gpu.plan(**kw), gpu.plan(**kw)
        for k in ("x", "y", "yaw", "v"):
            np.testing.assert_array_equal(b.nodes[k], b2.nodes[k])
        np.testing.assert_array_equal(b.features, b2.features)
        np.testing.assert_array_equal(b.paths, b2.paths)
        np.testing.assert_array_equal(b.candidates, a.candidates)
        np.testing.assert_array_equal(b.counts, a.counts)
        shares = layer_shares(b, a)
        assert min(shares[:3]) >= 0.99, shares
        assert b.selected >= 0 and not b.fallback


def test_the_memory_estimate_is_within_20_percent_of_what_a_cuda_planner_takes():
    for budget, actions in ((4096, 64), (65536, 64)):
        r = memory.measure(budget, actions, CUDA_DEVICES[0])
        assert 0.8 <= r["estimate_over_measured"] <= 1.2, r


def test_training_on_the_gpu_learns_what_numpy_learns_and_the_same_every_run(tmp_path):
    from drive_irl.config import TrainConfig, random_weights
    from drive_irl.irl.buffer import read_buffer
    from drive_irl.irl.record import record
    from drive_irl.irl.train import train

    from .conftest import small_config

    w = random_weights(5)
    record([(make("curvy", 3, length_m=300.0), None)], small_config(), w, str(tmp_path / "b.h5"), max_cycles=12)
    b = read_buffer(tmp_path / "b.h5")
    tc = TrainConfig(epochs=8, batch_size=3, seed=2, l2_search=False)
    host = train([b], w, tc)
    gpu, again = (train([b], w, tc, device=CUDA_DEVICES[0]) for _ in range(2))
    np.testing.assert_allclose(gpu.weights.theta, host.weights.theta, rtol=1e-3, atol=1e-6)
    assert gpu.weights.theta == again.weights.theta
    np.testing.assert_allclose([h["train_ed"] for h in gpu.history], [h["train_ed"] for h in host.history], rtol=1e-3)
    assert gpu.history[0]["train_od"] == pytest.approx(host.history[0]["train_od"], rel=1e-5)  # the same weights


def test_the_graph_profile_times_every_launch_of_a_cycle_within_one_replay():
    # bench's graph_profile: a timing event after every launch of the captured cycle; each op's share is
    # positive, the steps add up to the ops between the inputs and the backtrack, and planning is unchanged.
    import warp as wp

    from drive_irl.benchmarks.bench import graph_floor, graph_profile

    for _cpu, gpu, kw in cycles(512, 4):
        before = gpu.plan(**kw)
        prof = graph_profile(gpu, wp.get_device(CUDA_DEVICES[0]), 3)
        names = {name for t in range(gpu.H) for name, _ in gpu.step_ops(t)} | {"load_inputs", "backtrack"}
        assert set(prof["ops_ms"]) == names
        assert all(ms > 0.0 for ms in prof["ops_ms"].values())
        between = sum(v for k, v in prof["ops_ms"].items() if k not in ("load_inputs", "backtrack"))
        assert np.isclose(sum(prof["step_ms"]), between, rtol=0.05)
        assert prof["total_ms"] >= max(prof["step_ms"])
        again = gpu.plan(**kw)
        np.testing.assert_array_equal(before.features, again.features)
        break
    floor = graph_floor(wp.get_device(CUDA_DEVICES[0]), 20, 4096, 512, 3)
    assert floor["noop_one_thread"]["us_per_node"] > 0.0 and floor["sort_value"]["ms_per_sort"] > 0.0
