"""Feature maps by region: the same cells as the whole raster, a planner window that follows the car, memory that
follows the planning reach and not the road."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drive_irl.benchmarks import memory
from drive_irl.config import Config, FeatureConfig, PlannerConfig, VehicleConfig, configs_dir, load_weights
from drive_irl.layout import CH_DRIVABLE, CH_LANE_CENTER
from drive_irl.planner_warp.planner import Planner, estimate_bytes, window_tiles
from drive_irl.world.generators import make
from drive_irl.world.maps import OFF_ROAD, TILE, RoadMap, rasterize
from drive_irl.world.scenario import Lane, Scenario

from .conftest import run_cli

EXPERT = load_weights(configs_dir() / "weights" / "expert.toml").as_array()


def l_shaped(leg_m: float) -> Scenario:
    s = np.linspace(0.0, leg_m, max(2, int(leg_m / 5.0)))
    c = np.concatenate([np.stack([s, 0 * s], 1), np.stack([0 * s + leg_m, s], 1)[1:]])
    return Scenario("L", (Lane("l0", c, np.full(len(c), 3.6), 15.0),))


@pytest.mark.parametrize("kind", ["straight", "urban"])
def test_regions_and_tiles_hold_the_cells_of_the_whole_raster(kind):
    sc = make(kind, 2, length_m=300.0)
    road = RoadMap(sc)
    whole = road.dense()
    ny, nx = whole.shape
    rng = np.random.default_rng(0)
    for _ in range(4):
        i0, j0 = int(rng.integers(0, nx - 40)), int(rng.integers(0, ny - 40))
        w, h = int(rng.integers(2, min(400, nx - i0))), int(rng.integers(2, min(400, ny - j0)))
        np.testing.assert_array_equal(road.region(i0, j0, w, h).data, whole.data[j0 : j0 + h, i0 : i0 + w])
    win = road.window(0, 0, 2)  # tiles from the cache, float16
    h, w = min(ny, 2 * TILE), min(nx, 2 * TILE)
    np.testing.assert_array_equal(win.data[:h, :w].astype(np.float32), whole.data[:h, :w])
    # beyond the bounding box: off the road
    far = road.region(-500, -500, 8, 8).data
    np.testing.assert_array_equal(far, np.broadcast_to(OFF_ROAD, far.shape))


def test_a_lane_ends_where_it_ends_unless_another_goes_on():
    # one lane in two halves that join at x = 50 m: drivable across the joint, not beyond either open end
    c1 = np.array([[0.0, 0.0], [50.0, 0.0]])
    c2 = np.array([[50.0, 0.0], [100.0, 0.0]])
    w = np.full(2, 3.6)
    sc = Scenario("two", (Lane("a", c1, w, 15.0), Lane("b", c2, w, 15.0)))
    road = RoadMap(sc)
    x = np.array([-3.0, -0.5, 1.0, 49.9, 50.0, 50.1, 99.0, 100.5, 103.0])
    y = np.full_like(x, 1.5)  # 1.5 m off the centre line, inside the 1.8 m half width
    drv = road.sample(x, y)[:, CH_DRIVABLE]
    np.testing.assert_array_equal(drv > 0.5, [False, True, True, True, True, True, True, True, False])
    assert np.all(road.sample(x[3:6], y[3:6])[:, CH_LANE_CENTER] < 0.9)


def small(**kw):
    pc = dict(budget=64, actions_lon=4, actions_lat=4, horizon_steps=2, substeps=5)
    return Config(PlannerConfig(**pc), VehicleConfig(speed_max_mps=20.0), FeatureConfig(**kw))


def test_the_window_follows_the_car_and_plans_as_a_fixed_map_of_the_same_cells():
    sc = make("curvy", 1, length_m=500.0)
    cfg = small()
    road = RoadMap(sc, cfg.features)
    pl = Planner(cfg, road, sc.stop_lines, "cpu")
    assert pl.road is road, "the curvy road's box is larger than the window: the planner must use one"
    od = sc.demonstrations[0].odometry
    seen = set()
    for c, t in enumerate((1.0, 2.0, float(od.t[-1]) - 3.0)):
        s = od.at(t)
        start = {k: float(s[k][0]) for k in ("x", "y", "yaw", "v", "a", "delta")}
        a = pl.plan(start, EXPERT, t0=t, cycle=c, odometry=od)
        seen.add(pl.window_at)
        fixed = road.window(*pl.window_at, pl.window_n)
        fixed = type(fixed)(fixed.data.astype(np.float32), fixed.origin, fixed.resolution)
        b = Planner(cfg, fixed, sc.stop_lines, "cpu").plan(start, EXPERT, t0=t, cycle=c, odometry=od)
        assert a.n > 0 and not a.fallback
        np.testing.assert_array_equal(a.value, b.value)
        np.testing.assert_array_equal(a.features, b.features)
        np.testing.assert_array_equal(a.counts, b.counts)
        for k in ("x", "y", "yaw", "v"):
            for t, n in enumerate(a.counts):
                np.testing.assert_array_equal(a.nodes[k][t, :n], b.nodes[k][t, :n])
    assert len(seen) == 2, "the window moved once, from the first cycles to the last"


def test_memory_follows_the_planning_reach_not_the_road():
    cfg = small()
    sizes = []
    for leg in (200.0, 2000.0, 20000.0):
        road = RoadMap(l_shaped(leg), cfg.features)
        pl = Planner(cfg, road, (), "cpu")
        start = {"x": 5.0, "y": 0.0, "yaw": 0.0, "v": 10.0, "a": 0.0, "delta": 0.0}
        ps = pl.plan(start, EXPERT)
        assert ps.n > 0 and not ps.fallback
        sizes.append(pl.fmap.data.shape[0] * pl.fmap.data.shape[1])
        assert road._dense is None or leg == 200.0
    n = window_tiles(cfg, cfg.features.map_resolution_m)
    assert sizes[1] == sizes[2] == (n * TILE) ** 2
    assert estimate_bytes(cfg, sizes[2]) < 64 * 2**20
    with pytest.raises(Exception, match="more than the 40 M cells allowed"):
        rasterize(l_shaped(20000.0))  # the whole map at once is still refused


@pytest.mark.parametrize("budget, actions", [(4096, 64), (8192, 32)])
def test_the_memory_estimate_is_within_20_percent_of_what_a_planner_takes(budget, actions):
    # A fresh process's heap growth, the median of three planners; once in a CI run all three counted 40 % more
    # than the same process gives every other time (1.00x), so a count out of range is taken once more.
    r = memory.measure(budget, actions, "cpu")
    if not 0.8 <= r["estimate_over_measured"] <= 1.2:
        r = memory.measure(budget, actions, "cpu")
    assert 0.8 <= r["estimate_over_measured"] <= 1.2, r


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.floats(0, 120), st.floats(0, 120)), min_size=2, max_size=5, unique=True),
    st.lists(st.tuples(st.floats(0, 120), st.floats(0, 120)), min_size=2, max_size=3, unique=True),
    st.floats(2.0, 7.0),
    st.tuples(st.integers(-20, 500), st.integers(-20, 500), st.integers(2, 200), st.integers(2, 200)),
)
def test_any_region_of_any_road_equals_the_same_cells_of_the_whole_raster(a, b, width, box):
    lanes = []
    for i, pts in enumerate((a, b)):
        c = np.asarray(pts, dtype=np.float64)
        if np.min(np.linalg.norm(np.diff(c, axis=0), axis=1)) < 1.0:
            continue
        lanes.append(Lane(f"l{i}", c, np.full(len(c), width), 12.0, cost=0.5 * i))
    if not lanes:
        return
    road = RoadMap(Scenario("r", tuple(lanes)), FeatureConfig(map_resolution_m=0.5))
    whole = road.dense()
    i0, j0, w, h = box
    got = road.region(i0, j0, w, h).data
    ny, nx = whole.shape
    # the part of the box inside the bounding box equals the whole raster there; the rest is off the road
    a0, a1, b0, b1 = max(i0, 0), min(i0 + w, nx), max(j0, 0), min(j0 + h, ny)
    inside = np.zeros((h, w), dtype=bool)
    if a1 > a0 and b1 > b0:
        inside[b0 - j0 : b1 - j0, a0 - i0 : a1 - i0] = True
        np.testing.assert_array_equal(got[inside].reshape(b1 - b0, a1 - a0, -1), whole.data[b0:b1, a0:a1])
    assert np.all(got[~inside][:, CH_DRIVABLE] <= 0)


def test_the_longest_road_scenario_make_writes_is_shown_and_planned(tmp_path, capsys):
    sc = tmp_path / "long.json"
    small_toml = tmp_path / "small.toml"
    small_toml.write_text("[planner]\nbudget = 64\nactions_lon = 4\nactions_lat = 4\nhorizon_steps = 2\n")
    assert run_cli(["scenario", "make", "straight", "--length", "20000", "--out", str(sc)], capsys)[0] == 0
    code, out, err = run_cli(["scenario", "show", "--scenario", str(sc), "--out", str(tmp_path / "s.png")], capsys)
    assert code == 0 and "drawn at" in out, err
    code, out, err = run_cli(
        ["plan", "--scenario", str(sc), "--cycles", "3", "--config", str(small_toml), "--out", str(tmp_path / "p")],
        capsys,
    )
    assert code == 0 and "0 fallbacks" in out, err
