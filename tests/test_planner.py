from dataclasses import replace

import numpy as np
import pytest
import warp as wp

from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
from drive_irl.errors import InputError
from drive_irl.kernels.layout import PlanParams
from drive_irl.kernels.pruning import step_size
from drive_irl.layout import STATE_KEYS, K
from drive_irl.planner_warp.compare import twin_share
from drive_irl.planner_warp.planner import Planner
from drive_irl.planner_warp.reference import plan_reference, prune_reference
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize
from drive_irl.world.scenario import Lane, Scenario

from .conftest import DEVICES, small_config

EXPERT = load_weights(configs_dir() / "weights" / "expert.toml").as_array()


@pytest.fixture(scope="module")
def urban():
    sc = make("urban", 1, length_m=500.0)
    return sc, rasterize(sc)


def leaf_states(ps):
    return np.stack([ps.nodes[k][-1, : ps.n] for k in ("x", "y", "yaw", "v")], axis=1)


def assert_same_policy_set(a, b, min_share=0.97, rtol=2e-3, atol=2e-4):
    """Same policy set up to float32 rounding: counts agree, and (nearly) every leaf of one has a twin in the
    other with the same end state, features, value and projection distance. Near-ties in pruning may swap a few
    policies for neighbours with the same end state but another history; those count as misses."""
    assert abs(a.n - b.n) <= max(1, int(0.02 * b.n))
    share = twin_share(a, b, rtol=rtol, atol=atol)
    assert share >= min_share, f"only {share:.4f} of the policies match"


@pytest.mark.parametrize("device", DEVICES)
def test_warp_cycle_matches_numpy_reference(urban, device):
    sc, fmap = urban
    cfg = small_config()
    demo = sc.demonstrations[0]
    red = sc.stop_lines[0].red[0][0]
    # the light green again 1.3 s into the horizon of a cycle that approaches it (the window ends in a transition)
    short = (replace(sc.stop_lines[0], red=((red, red + 5.3),)),)
    # free road, approaching the red stop line, the light turning red within a transition, and green
    for t, lines in ((3.0, sc.stop_lines), (red + 4.0, sc.stop_lines), (red - 1.3, sc.stop_lines), (red + 4.0, short)):
        pl = Planner(cfg, fmap, lines, device)
        s = demo.odometry.at(t)
        start = {k: float(s[k][0]) for k in ("x", "y", "yaw", "v", "a", "delta")}
        ps = pl.plan(start, EXPERT, t0=t, cycle=5, odometry=demo.odometry)
        ref = plan_reference(cfg, fmap, lines, start, EXPERT, t0=t, cycle=5, odometry=demo.odometry)
        assert ps.n > 10
        np.testing.assert_array_equal(ps.valid_candidates, ref.valid_candidates)
        assert_same_policy_set(ps, ref)
        assert ps.selected >= 0 and not ps.fallback
        assert np.all(ps.distance > 0)
        # trajectories: every path starts at the start state and follows its parents
        tr = ps.trajectory(ps.selected)
        assert tr[0, 0] == pytest.approx(start["x"], abs=1e-4)
        assert np.all(np.diff(tr[:, 0]) >= -1e-3)


def test_pruning_is_deterministic_and_ties_break_by_index(small_cfg):
    from drive_irl.planner_warp.planner import plan_params

    fmap = rasterize(make("straight", 0, with_demo=False, length_m=100.0))
    p = plan_params(small_cfg, fmap)
    n = 200
    c = {
        "x": np.repeat(np.arange(10, dtype=np.float32), 20),
        "y": np.zeros(n, np.float32),
        "yaw": np.zeros(n, np.float32),
        "v": np.full(n, 5.0, np.float32),
        "value": np.full(n, -1.0, np.float32),
        "label": np.zeros(n, np.int32),
    }
    c["label"][0] = 1
    keep = prune_reference(c, 1000, p)
    # one survivor per x cell (ten cells); equal values: the lowest index wins; the labelled one never
    assert len(keep) == 10 and 0 not in keep
    assert sorted(keep) == [1] + list(range(20, 200, 20))


def test_policy_set_is_diverse_on_a_multilane_road():
    sc = make("straight", 2, with_demo=False, length_m=400.0)
    fmap = rasterize(sc)
    cfg = Config(PlannerConfig(budget=512, actions_lon=8, actions_lat=8, substeps=5))
    pl = Planner(cfg, fmap, (), "cpu")
    lane = sc.lanes[0].centerline
    yaw = float(np.arctan2(*(lane[1] - lane[0])[::-1]))
    start = {"x": float(lane[10, 0]), "y": float(lane[10, 1]), "yaw": yaw, "v": 15.0, "a": 0.0, "delta": 0.0}
    ps = pl.plan(start, EXPERT)
    leaves = leaf_states(ps)
    d = leaves[:, :2] - np.array([start["x"], start["y"]])
    lateral = -d[:, 0] * np.sin(yaw) + d[:, 1] * np.cos(yaw)
    keep_lane = (np.abs(lateral) < 1.0) & (leaves[:, 3] > 13.0)
    change = lateral > 2.5  # into the next lane to the left
    braking = leaves[:, 3] < 15.0 - 4.0
    assert keep_lane.sum() > 10 and change.sum() > 10 and braking.sum() > 10
    assert ps.n >= 0.9 * cfg.planner.budget


def one_lane():
    c = np.stack([np.linspace(0, 300, 61), np.zeros(61)], axis=1)
    return Scenario("one", (Lane("a", c, np.full(61, 3.5), 20.0),), (c + [0, -1.75], c + [0, 1.75]))


def test_every_policy_invalid_gives_the_braking_fallback():
    sc = one_lane()
    fmap = rasterize(sc)
    cfg = small_config(horizon_steps=8)
    pl = Planner(cfg, fmap, (), "cpu")
    start = {"x": 50.0, "y": 1.5, "yaw": 0.6, "v": 20.0, "a": 0.0, "delta": 0.0}  # leaving the road, fast
    ps = pl.plan(start, EXPERT)
    assert ps.fallback and ps.selected == -1 and ps.n == 0
    fb = ps.fallback_states
    assert fb.shape == (9, 6) and fb[-1, 3] < start["v"] and np.all(np.diff(fb[:, 3]) <= 1e-9)


def test_bad_planner_inputs():
    sc = one_lane()
    pl = Planner(small_config(), rasterize(sc), (), "cpu")
    ok = {"x": 50.0, "y": 0.0, "yaw": 0.0, "v": 10.0, "a": 0.0, "delta": 0.0}
    with pytest.raises(InputError, match="off the map"):
        pl.plan({**ok, "x": 5000.0}, EXPERT)
    with pytest.raises(InputError, match=f"{K} finite numbers"):
        pl.plan(ok, np.ones(5))
    with pytest.raises(InputError, match="not finite"):
        pl.plan({**ok, "v": float("nan")}, EXPERT)
    with pytest.raises(InputError, match="not available"):
        Planner(small_config(), rasterize(sc), (), "cuda:7")


def test_same_seed_same_policy_set_and_seed_changes_it():
    sc = one_lane()
    fmap = rasterize(sc)
    start = {"x": 50.0, "y": 0.0, "yaw": 0.0, "v": 10.0, "a": 0.0, "delta": 0.0}
    a = Planner(small_config(), fmap, (), "cpu").plan(start, EXPERT)
    b = Planner(small_config(), fmap, (), "cpu").plan(start, EXPERT)
    c = Planner(small_config(seed=9), fmap, (), "cpu").plan(start, EXPERT)
    np.testing.assert_array_equal(a.features, b.features)
    assert not np.array_equal(a.features, c.features)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("pool, columns", [(8, 6), (1, 60)])
def test_warp_pruning_matches_reference_on_ties_and_crowded_cells(device, rng, pool, columns):
    """The kernels' pruning (hash table of cells, atomics, sorts) keeps exactly the reference's candidates in
    the same order, with many equal values and many candidates per cell; the table is empty afterwards. With
    a pool of 8 x budget the winners (at most 72 cells) fit the compact list and only they are sorted; with a
    pool of 1 x budget and up to 720 cells they do not, and the step sorts every candidate."""

    from drive_irl.planner_warp.planner import plan_params

    cfg = small_config(diversity_pool=pool)
    fmap = rasterize(make("straight", 0, with_demo=False, length_m=100.0))
    pl = Planner(cfg, fmap, (), device)
    if pl.compact_min is not None:
        pl.compact_min = 0  # every step with more candidates than the pool sorts its winners alone, CUDA too
    m = pl.M
    c = {
        "x": rng.integers(0, columns, m).astype(np.float32) * 0.5 + 0.1,
        "y": rng.integers(0, 4, m).astype(np.float32),
        "yaw": np.zeros(m, np.float32),
        "v": rng.integers(0, 3, m).astype(np.float32) + 0.2,
        "value": -rng.integers(0, 5, m).astype(np.float32),
        "label": (rng.random(m) < 0.1).astype(np.int32),
    }
    for k in ("x", "y", "yaw", "v", "value", "label"):
        getattr(pl.cand, k).assign(c[k])
    pl.cand.parent.assign(np.arange(m, dtype=np.int32))
    t = next(t for t in range(pl.H) if pl.step_candidates(t) == m)  # the first step whose layer can hold N states
    pl.launch_prune(t)
    n = int(pl.nodes.count.numpy()[t + 1])
    got = pl.nodes.parent.numpy()[(t + 1) * pl.N : (t + 1) * pl.N + n]
    want = prune_reference(c, pl.N, plan_params(cfg, fmap))
    assert 20 <= len(want) <= pl.N
    np.testing.assert_array_equal(got, want)
    assert np.all(pl.table_keys.numpy() == -1) and np.all(pl.table_best.numpy() == 0)
    if pl.compact_min is not None:
        assert pl.overflow.numpy()[t] == int(pool == 1)
    valid = c["label"] == 0
    assert pl.n_valid.numpy()[t] == valid.sum()


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("pool", [8, 1])
def test_cycles_that_sort_only_the_winners_plan_what_sorting_every_candidate_plans(device, pool):
    """Whole cycles (on CUDA graph replays, the overflow read by a conditional node) whose full steps sort only
    their winners, which fit the compact list with a pool of 8 x budget and overflow it with 1 x budget, plan
    the very policy sets of the same planner sorting every candidate."""
    sc = make("curvy", 3, length_m=400.0)
    fmap = rasterize(sc)
    cfg = Config(PlannerConfig(budget=256, actions_lon=4, actions_lat=4, diversity_pool=pool))
    alone, every = (Planner(cfg, fmap, sc.stop_lines, device) for _ in range(2))
    if alone.compact_min is None:
        pytest.skip("this CUDA has no conditional graph nodes")
    alone.compact_min, every.compact_min = 0, None
    demo = sc.demonstrations[0]
    for c, t in enumerate((2.0, 10.0, 20.0)):
        s = demo.odometry.at(t)
        start = {k: float(s[k][0]) for k in ("x", "y", "yaw", "v", "a", "delta")}
        kw = dict(start=start, weights=EXPERT, t0=t, cycle=c, odometry=demo.odometry)
        a, b = alone.plan(**kw), every.plan(**kw)
        for got, want in ((a.features, b.features), (a.distance, b.distance), (a.paths, b.paths)):
            np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(a.valid_candidates, b.valid_candidates)
        assert np.all(alone.overflow.numpy()[2:] == int(pool == 1))  # the full steps, each by the branch meant


def test_strata_cover_the_feasible_box_with_one_sample_each(urban):
    """Every stratum of the (a1, delta1) box holds its sample, and the samples span the whole box."""
    from drive_irl.planner_warp.planner import plan_params
    from drive_irl.planner_warp.reference import sample_actions

    _, fmap = urban
    cfg = small_config(actions_lon=4, actions_lat=4)
    p = plan_params(cfg, fmap)
    n = 64
    v0, a0, d0 = np.full(n, 10.0, np.float32), np.zeros(n, np.float32), np.zeros(n, np.float32)
    a1, d1 = sample_actions(v0, a0, d0, np.arange(n), 1, 3, p)
    lo, hi = max(p.a_min, -p.dj), min(p.a_max, p.dj)
    w = (hi - lo) / p.n_lon
    i_lon = np.arange(p.n_actions) // p.n_lat
    assert np.all(a1 >= lo + i_lon * w - 1e-5) and np.all(a1 <= lo + (i_lon + 1) * w + 1e-5)
    assert np.ptp(a1, axis=1).min() > 0.5 * (hi - lo)
    assert np.all(np.abs(d1) <= p.dd + 1e-6) and np.ptp(d1, axis=1).min() > 0.5 * p.dd


@pytest.mark.parametrize("device", DEVICES)
def test_every_state_draws_the_steady_action_exactly(urban, device):
    """Each state's action set holds the steady action (end acceleration as close to 0 as the jerk reach allows,
    the wheel held) exactly once, the kernel equals its NumPy twin, and the other strata keep their jitter."""
    from drive_irl.planner_warp.planner import plan_params
    from drive_irl.planner_warp.reference import sample_actions

    _, fmap = urban
    cfg = small_config(actions_lon=5, actions_lat=4)
    pl = Planner(cfg, fmap, (), device)
    p = plan_params(cfg, fmap)
    rng = np.random.default_rng(3)
    n = pl.N
    v0 = rng.uniform(0.0, 30.0, n).astype(np.float32)
    a0 = rng.uniform(-5.0, 2.5, n).astype(np.float32) * (rng.random(n) < 0.7)  # a0 = 0: the steady on a border
    bound = np.arctan(p.wheelbase * p.a_lat_max / np.maximum(v0.astype(np.float64) ** 2, 1e-3))  # the wheel can hold
    d0 = (rng.uniform(-0.5, 0.5, n) * np.minimum(bound, p.delta_max) * (rng.random(n) < 0.8)).astype(np.float32)
    t = next(t for t in range(pl.H) if pl.step_candidates(t) == pl.M)  # the first layer that can hold N states
    for k, val in (("v", v0), ("a", a0), ("delta", d0)):
        arr = np.zeros((pl.H + 1) * n, np.float32)
        arr[t * n : (t + 1) * n] = val
        getattr(pl.nodes, k).assign(arr)
    cnt = pl.nodes.count.numpy()
    cnt[t] = n
    pl.nodes.count.assign(cnt)
    pl.launch_sample(t)
    got = pl.cand.action.numpy().reshape(n, p.n_actions, 2)
    a1, d1 = sample_actions(v0, a0, d0, np.arange(n), t, int(pl.inp.dyn.numpy()[1]), p)
    np.testing.assert_allclose(got[..., 0], a1, rtol=0, atol=1e-6)  # CUDA contracts to fused multiply-adds
    np.testing.assert_allclose(got[..., 1], d1, rtol=0, atol=1e-7)  # atan: one float32 ulp apart
    np.testing.assert_array_equal(got[..., 1] == d0[:, None], d1 == d0[:, None])
    a_s = np.clip(0.0, np.maximum(np.maximum(p.a_min, a0 - p.dj), -p.a_fric), np.minimum(p.a_max, a0 + p.dj))
    for a_got, d_got in ((a1, d1), (got[..., 0], got[..., 1])):  # the reference, then the device
        steady = (np.abs(a_got - a_s[:, None]) < 1e-6) & (d_got == d0[:, None])
        assert np.all(steady.sum(axis=1) == 1)
    assert len(np.unique(a1)) > 0.9 * a1.size - n  # the rest stay jittered


def _ideal_stop(v, a, b, j, dt=1e-5):
    """Distance to a standstill braking as hard as deceleration b and jerk j allow (fine Euler steps)."""
    s = 0.0
    while v > 0:
        a = max(a - j * dt, -b)
        s += v * dt + 0.5 * a * dt * dt
        v += a * dt
    return s


def test_stop_bound_is_the_jerk_limited_stop_and_below_every_sampled_brake():
    from drive_irl.planner_warp.reference import stop_bound
    from drive_irl.world.vehicle import profile_speed, smoothstep

    cfg = Config()
    b, j, T = cfg.vehicle.decel_max_mps2, cfg.vehicle.jerk_max_mps3, cfg.planner.transition_s
    dj = j * T / 1.5
    for v, a in [(0.48, -2.39), (1.42, -1.38), (10.0, 0.0), (10.5, 2.67), (25.0, -5.9), (3.0, 1.0)]:
        d, t = stop_bound(np.float32(v), np.float32(a), b, j)
        assert float(d) == pytest.approx(_ideal_stop(v, a, b, j), rel=1e-3, abs=1e-4)
        # the sampler's hardest braking: every transition lowers the end acceleration by its jerk reach
        s, vv, a0, tau = 0.0, v, a, np.linspace(0, T, 2001)
        while vv > 0:
            a1 = max(-b, a0 - dj)
            vp = np.array([profile_speed(vv, a0, a1, T, x, x / T) for x in tau])
            stop = np.argmax(vp <= 0) if np.any(vp <= 0) else len(tau)
            s += np.trapezoid(np.maximum(vp[:stop], 0), tau[:stop]) if stop > 1 else 0.0
            if stop < len(tau):
                break
            vv, a0 = vp[-1], a1
        assert s >= float(d) - 1e-3
        assert float(t) > 0
    assert stop_bound(np.float32(0.0), np.float32(-1.0), b, j) == (0.0, 0.0)
    assert smoothstep(1.0) == pytest.approx(1.0)


def red_line_road(red=((0.0, 1e6),)):
    from drive_irl.world.scenario import StopLine

    sc = one_lane()
    stop = StopLine("s", np.array([[100.0, -1.75], [100.0, 1.75]]), red=red, approach_yaw=0.0)
    return Scenario("red", sc.lanes, sc.road_edges, stop_lines=(stop,))


def one_transition(sc, start, device, t0=1.0, **cfg_kw):
    """The candidates of a single expansion from ``start``: Warp's labels and deltas, and the NumPy reference
    (whose positions are in the planner's local frame; ``ref["x0"]`` is the frame's world x)."""
    from dataclasses import replace

    from drive_irl.planner_warp.planner import plan_params, to_local
    from drive_irl.planner_warp.reference import expand_reference

    fmap = rasterize(sc)
    cfg = small_config(horizon_steps=1, **cfg_kw)
    pl = Planner(cfg, fmap, sc.stop_lines, device)
    pl.plan(start, EXPERT, t0=t0)
    n = cfg.planner.actions
    got = {"label": pl.cand.label.numpy()[:n].copy(), "delta": pl.cand.delta.numpy()[:n].copy()}
    parents = {k: np.array([v], np.float32) for k, v in zip(STATE_KEYS, to_local(start, pl.origin), strict=True)}
    parents["feat"], parents["dist"] = np.zeros((1, K), np.float32), np.zeros(1, np.float32)
    local_map = replace(fmap, origin=(0.0, 0.0))
    p = plan_params(cfg, fmap)
    ref = expand_reference(parents, 0, True, local_map, pl.inp.stops.numpy()[0], None, EXPERT, t0, 0, p)
    ref["x0"] = pl.origin[0]
    np.testing.assert_array_equal(got["label"], ref["label"])
    np.testing.assert_allclose(got["delta"], ref["delta"], atol=1e-6)
    return got, ref, cfg


@pytest.mark.parametrize("device", DEVICES)
def test_states_that_cannot_stop_before_a_red_line_are_labelled(device):
    """One transition from 20 m before a red line at 10 m/s: the fast candidates can no longer stop before it
    (jerk-limited full braking) and get the red-light label without having crossed; Warp and NumPy agree."""
    from drive_irl.layout import LABEL_RED_LIGHT
    from drive_irl.planner_warp.reference import stop_bound

    start = {"x": 80.0, "y": 0.0, "yaw": 0.0, "v": 10.0, "a": 0.0, "delta": 0.0}
    _, ref, cfg = one_transition(red_line_road(), start, device, actions_lon=8, actions_lat=2)
    n = cfg.planner.actions
    red = (ref["label"] & LABEL_RED_LIGHT) != 0
    line = 100.0 - ref["x0"]  # the stop line's x in the local frame
    assert np.all(ref["x"] < line)  # nobody crossed within the transition
    assert 0 < red.sum() < n
    dist, _ = stop_bound(ref["v"], ref["a"], cfg.vehicle.decel_max_mps2, cfg.vehicle.jerk_max_mps3)
    np.testing.assert_array_equal(red, dist > line - ref["x"])
    # the same states once the light has turned green are not labelled
    got, _, _ = one_transition(red_line_road(red=((0.0, 0.5),)), start, device, actions_lon=8, actions_lat=2)
    assert not np.any(got["label"] & LABEL_RED_LIGHT)


@pytest.mark.parametrize("device", DEVICES)
def test_the_wheel_holds_while_the_car_stands(device):
    """Waiting at a red line: actions that keep the car at rest keep its wheel angle (no feature sees steering
    at standstill, so it would wander); actions that pull away steer as sampled."""
    start = {"x": 95.0, "y": 0.0, "yaw": 0.0, "v": 0.0, "a": 0.0, "delta": 0.05}
    got, ref, _ = one_transition(red_line_road(), start, device, actions_lon=4, actions_lat=4)
    rest = ref["v"] == 0
    assert 0 < rest.sum() < len(rest)
    np.testing.assert_array_equal(got["delta"][rest], np.float32(0.05))
    assert np.ptp(got["delta"][~rest]) > 0.05


def test_no_fallback_where_a_cell_winner_could_not_stop_before_the_red_line():
    """Regression: cycle 153 of the closed-loop urban drive at paper scale (H100, expert weights, seed 0) fell
    back to braking: 2.2 m/s at 1.4 m before the red line, the best state of every cell two steps on could no
    longer stop before it, while a slower state of the same cell could."""
    from drive_irl.config import load_config

    cfg = load_config(configs_dir() / "planner.toml")
    sc = make("urban", 0)
    pl = Planner(cfg, rasterize(sc, cfg.features), sc.stop_lines, "cpu")
    start = {
        "x": 362.5564484163836,
        "y": -1.508884014860217,
        "yaw": -0.012276220165276628,
        "v": 2.216309118512804,
        "a": -1.819978750609457,
        "delta": 0.038746710501610195,
    }
    ps = pl.plan(start, EXPERT, t0=30.6, cycle=153)
    assert not ps.fallback and ps.n >= 1
    row = pl.inp.stops.numpy()[0, 0]  # the line's middle and approach direction
    along = (ps.nodes["x"][-1, : ps.n] - row[0]) * row[2] + (ps.nodes["y"][-1, : ps.n] - row[1]) * row[3]
    assert np.all(along < 0)  # every policy stops before the line


def test_a_drive_that_cannot_make_progress_ends_with_its_reason(tmp_path):
    """A stop line that is always red: the closed-loop drive stops waiting after STALL_S of no progress instead
    of running to the cycle limit, and says why."""
    from drive_irl.planner_warp.mpc import STALL_S, drive_closed_loop

    sc = red_line_road(red=((-1e9, 1e9),))
    fmap = rasterize(sc)
    cfg = small_config(budget=32, actions_lon=4, actions_lat=2)
    res = drive_closed_loop(sc, fmap, cfg, EXPERT, Planner(cfg, fmap, sc.stop_lines, "cpu"), period_s=1.0)
    assert res.stopped.startswith("no progress") and not res.reached_end
    traj = res.trajectory()
    assert traj[-1, 1] < 100.0  # still before the red line
    assert STALL_S <= traj[-1, 0] <= 400.0  # [s] waited at least STALL_S, far below the cycle limit


def test_a_cycle_without_a_valid_policy_drives_on_the_previous_plan_while_it_is_clear(monkeypatch, tmp_path):
    """Closed loop on a straight road: when a cycle finds no valid policy, the car drives on along the plan it
    was following (the same states, not the braking fallback) while that plan stays on the road and clear of
    the vehicles; once too little of it is left, the braking fallback takes over."""
    from drive_irl.planner_warp import mpc
    from drive_irl.planner_warp.planner import braking_fallback
    from drive_irl.world.traffic import TrafficInputs

    sc = make("straight", 0, length_m=400.0)
    fmap = rasterize(sc)
    cfg = small_config(budget=32, actions_lon=4, actions_lat=2)
    pl = Planner(cfg, fmap, sc.stop_lines, "cpu")
    plan = pl.plan
    lost = {3, 4}  # cycles that find nothing

    def planning(start, weights, t0=0.0, cycle=0, **kw):
        ps = plan(start, weights, t0=t0, cycle=cycle, **kw)
        if cycle in lost:
            ps.fallback, ps.selected = True, -1
            ps.fallback_states = braking_fallback(start, cfg)
        return ps

    monkeypatch.setattr(pl, "plan", planning)
    from drive_irl.planner_warp.frames import FrameLog, read_frames

    log = FrameLog(tmp_path / "frames.h5", "plan", cfg.planner.horizon_steps)
    res = mpc.drive_closed_loop(sc, fmap, cfg, EXPERT, pl, cycles=6, frames=log)
    log.close()
    fr = read_frames(tmp_path / "frames.h5")
    assert fr.fallback.tolist() == [0, 0, 0, 2, 2, 0]  # frames draw the plan driven on, not the braking
    np.testing.assert_allclose(fr.selected_xy[3, 0], fr.start[3, :2], atol=1e-4)
    kept = [c["kept_plan"] for c in res.cycles]
    assert kept == [False, False, False, True, True, False]
    assert [c["fallback"] for c in res.cycles] == [c in lost for c in range(6)]
    assert mpc.summarize(res, cfg, "cpu")["kept_plan_cycles"] == 2
    # the driven states of cycles 2 to 4 are those of cycle 2's plan
    period, traj = cfg.planner.period_s, res.trajectory()
    t2 = 2 * period
    row = traj[np.argmin(np.abs(traj[:, 0] - t2))]
    s2 = {k: float(v) for k, v in zip(STATE_KEYS, row[1:], strict=True)}
    full = mpc.execute(plan(s2, EXPERT, t0=t2, cycle=2), s2, 3 * period, cfg)
    drove = traj[(traj[:, 0] > t2 + 1e-9) & (traj[:, 0] <= t2 + 3 * period + 1e-9)]
    np.testing.assert_allclose(drove[:, 1], full["x"][1:], atol=1e-9)
    np.testing.assert_allclose(drove[:, 4], full["v"][1:], atol=1e-9)
    # what it checks: the rest of a plan must hold a period, stay on the road and miss every vehicle
    rest = mpc.plan_rest(full, period)
    assert mpc.rest_is_clear(rest, t2 + period, period, sc, None, fmap, cfg)
    assert not mpc.rest_is_clear(mpc.plan_rest(full, 2.5 * period), t2, period, sc, None, fmap, cfg)
    n = cfg.planner.horizon_steps * cfg.planner.substeps
    i = len(rest["x"]) // 2
    poses = np.zeros((n, 1, 4))
    poses[:, 0] = [rest["x"][i], rest["y"][i], np.cos(rest["yaw"][i]), np.sin(rest["yaw"][i])]
    size = np.array([[2.4, 1.0, 0.0, 0.0]], np.float32)  # half length and width [m]
    parked = TrafficInputs(["parked"], size, poses, np.zeros((n, 1), np.float32))
    assert not mpc.rest_is_clear(rest, t2 + period, period, sc, parked, fmap, cfg)
    off = {**rest, "y": rest["y"] + 50.0}
    assert not mpc.rest_is_clear(off, t2 + period, period, sc, None, fmap, cfg)


@wp.kernel(enable_backward=False)
def _step_sizes_kernel(p: PlanParams, out: wp.array(dtype=int)):
    t = wp.tid()
    out[t] = step_size(t, p)


@pytest.mark.parametrize("budget, lon, lat", [(64, 4, 4), (100, 3, 3), (4096, 8, 8)])
def test_step_sizes_bound_each_layer_and_the_kernels_agree(budget, lon, lat):
    """Step t launches A for each state layer t can hold, min(N, A^t): the host's sizes and the kernels' agree,
    and a planned cycle never keeps more states in a layer than its step allows."""
    from drive_irl.planner_warp.planner import plan_params, step_sizes

    cfg = small_config(budget=budget, actions_lon=lon, actions_lat=lat)
    pc = cfg.planner
    fmap = rasterize(make("straight", 0, with_demo=False, length_m=100.0))
    sizes = step_sizes(pc.budget, pc.actions, pc.horizon_steps)
    a = pc.actions
    assert sizes == [min(pc.budget, a**t) * a for t in range(pc.horizon_steps)]
    out = wp.zeros(pc.horizon_steps, dtype=int, device="cpu")
    wp.launch(_step_sizes_kernel, dim=pc.horizon_steps, inputs=[plan_params(cfg, fmap)], outputs=[out], device="cpu")
    assert out.numpy().tolist() == sizes
    if budget <= 100:
        ps = Planner(cfg, fmap, (), "cpu").plan(
            {"x": 20.0, "y": 0.0, "yaw": 0.0, "v": 8.0, "a": 0.0, "delta": 0.0}, EXPERT
        )
        assert all(int(c) * a <= s for c, s in zip(ps.counts[:-1], sizes, strict=True))
