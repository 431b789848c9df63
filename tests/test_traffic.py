"""Other road users: the scenario format, prediction, the collision check and traffic features against their
NumPy twins, the synthetic traffic and its driver, log replay in recording."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import warp as wp

from drive_irl import layout as L
from drive_irl.config import Config, TrafficConfig, configs_dir, load_weights
from drive_irl.errors import InputError
from drive_irl.kernels.layout import CycleInputs, PlanParams
from drive_irl.kernels.reach import node_reach
from drive_irl.kernels.vehicle import action_box
from drive_irl.planner_warp.planner import Planner
from drive_irl.planner_warp.reference import plan_reference
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize
from drive_irl.world.odometry import Odometry
from drive_irl.world.scenario import Vehicle, read_scenario, scenario_to_dict, write_scenario
from drive_irl.world.traffic import boxes_overlap, gaps, overlapping_at, predict, traffic_inputs
from drive_irl.world.vehicle import integrate_transition

from .conftest import DEVICES, small_config
from .test_planner import assert_same_policy_set

EXPERT = load_weights(configs_dir() / "weights" / "expert.toml").as_array()


def along_lane(vid, start, ahead, lateral, v, t0=0.0, t_end=30.0, length=4.5, width=1.8):
    """A vehicle at constant speed v parallel to the start pose's heading, ``ahead`` and ``lateral`` [m] of it at
    t0."""
    c, s = math.cos(start["yaw"]), math.sin(start["yaw"])
    t = np.arange(0.0, t_end, 0.5)
    along = ahead + v * (t - t0)
    x = start["x"] + c * along - s * lateral
    y = start["y"] + s * along + c * lateral
    cols = {"t": t, "x": x, "y": y, "yaw": np.full(len(t), start["yaw"]), "v": np.full(len(t), v)}
    return Vehicle(vid, length, width, Odometry.from_columns(cols, vid))


@pytest.fixture(scope="module")
def road():
    sc = make("straight", 1, length_m=400.0)
    demo = sc.demonstrations[0]
    t0 = 5.0
    s = demo.odometry.at(t0)
    start = {k: float(s[k][0]) for k in L.STATE_KEYS}
    return sc, demo, t0, start


@pytest.mark.parametrize("device", DEVICES)
def test_traffic_kernel_matches_numpy_reference(road, device):
    """Collision labels and the three traffic features of the kernels equal their NumPy twins; a slower car
    ahead and a car coming up in the next lane label some transitions and give every feature a value."""
    sc, demo, t0, start = road
    sc = replace(
        sc,
        vehicles=(
            along_lane("lead", start, 30.0, 0.0, 8.0, t0=t0),
            along_lane("side", start, -15.0, -2.6, start["v"] + 1.0, t0=t0),
        ),
    )
    cfg = small_config()
    fmap = rasterize(sc)
    tr = traffic_inputs(sc.vehicles, start, t0, cfg)
    assert tr.ids == ["side", "lead"] and tr.sizes[:, L.V_OTHER_LANE].tolist() == [1.0, 0.0]
    pl = Planner(cfg, fmap, (), device)
    ps = pl.plan(start, EXPERT, t0=t0, cycle=3, odometry=demo.odometry, traffic=tr)
    ref = plan_reference(cfg, fmap, (), start, EXPERT, t0=t0, cycle=3, odometry=demo.odometry, traffic=tr)
    free = pl.plan(start, EXPERT, t0=t0, cycle=3, odometry=demo.odometry)
    np.testing.assert_array_equal(ps.valid_candidates, ref.valid_candidates)
    assert_same_policy_set(ps, ref)
    assert ps.valid_candidates[-1] < free.valid_candidates[-1], "some transitions should hit a vehicle"
    f = ps.features
    assert f[:, L.F_HEADWAY_AHEAD].min() > 0 and f[:, L.F_CLOSING_AHEAD].max() > 0
    assert f[:, L.F_HEADWAY_BEHIND].max() > 0 and f[:, L.F_HEADWAY_BEHIND].min() == 0  # only those moving over
    assert np.all(free.features[:, L.F_HEADWAY_AHEAD :] == 0)


def spread_traffic(start, t0, n=60, seed=4):
    """n vehicles over five lanes (lateral -7.4 to 7.4 m), 60 m behind to 90 m ahead of the start, each at its
    own speed and slightly off its lane's heading; none in the start's lane from 25 m behind to 35 m ahead."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        lane = rng.integers(-2, 3)
        ahead = rng.uniform(-60, 90)
        if lane == 0 and -25 < ahead < 35:
            ahead += 60
        v = along_lane(
            f"v{i}",
            start,
            ahead,
            3.7 * lane + rng.uniform(-0.6, 0.6),
            rng.uniform(5.0, 25.0),
            t0=t0,
            length=rng.uniform(4.0, 6.0),
            width=rng.uniform(1.6, 2.5),
        )
        o = v.track
        yaw = o.yaw + rng.uniform(-0.03, 0.03)
        out.append(replace(v, track=Odometry.from_columns({"t": o.t, "x": o.x, "y": o.y, "yaw": yaw, "v": o.v}, v.id)))
    return tuple(out)


@pytest.mark.parametrize("device", DEVICES)
def test_many_vehicles_the_kernel_matches_numpy_reference(road, device):
    """60 vehicles over five lanes, 36 of them uploaded (beyond the 32 that Nodes.reach can leave out of a
    transition): the kernel's policy set equals the reference's, which looks at every vehicle at every sub-step."""
    sc, demo, t0, start = road
    sc = replace(sc, vehicles=spread_traffic(start, t0))
    cfg = small_config()
    cfg = replace(cfg, traffic=replace(cfg.traffic, max_vehicles=36))
    fmap = rasterize(sc)
    tr = traffic_inputs(sc.vehicles, start, t0, cfg)
    assert tr.n == 36
    pl = Planner(cfg, fmap, (), device)
    ps = pl.plan(start, EXPERT, t0=t0, cycle=2, odometry=demo.odometry, traffic=tr)
    ref = plan_reference(cfg, fmap, (), start, EXPERT, t0=t0, cycle=2, odometry=demo.odometry, traffic=tr)
    np.testing.assert_array_equal(ps.valid_candidates, ref.valid_candidates)
    assert_same_policy_set(ps, ref)
    assert ps.features[:, L.F_HEADWAY_AHEAD].max() > 0


@wp.kernel(enable_backward=False)
def _masks(
    tr: wp.array(dtype=float),
    layer: int,
    inp: CycleInputs,
    p: PlanParams,
    out: wp.array(dtype=int),
    box: wp.array(dtype=wp.vec4),
):
    i = wp.tid()
    o = 6 * i
    out[i] = int(node_reach(tr[o], tr[o + 1], tr[o + 2], tr[o + 3], tr[o + 4], tr[o + 5], 0, layer, inp, p))
    box[i] = action_box(tr[o + 3], tr[o + 4], tr[o + 5], p)


def test_vehicles_left_out_of_a_state_stay_beyond_its_lateral_reach(road):
    """Nodes.reach is a bound: for random states (speeds 0 to 30 m/s, accelerations -6 to 3 m/s^2, wheel angles
    up to 0.3 rad) no vehicle it leaves out overlaps the ego (boxes grown by the margin) or is in its corridor at
    any sub-step of any transition the state can sample (the corners of its action box and points inside it,
    integrated in float64), and on highway-like states it leaves out a good share of them."""
    sc, demo, t0, start = road
    sc = replace(sc, vehicles=spread_traffic(start, t0))
    cfg = small_config()
    tr = traffic_inputs(sc.vehicles, start, t0, cfg)
    pl = Planner(cfg, rasterize(sc), (), "cpu")
    pl.set_inputs(start, EXPERT, t0, 0, demo.odometry, tr)
    pl.run_cycle()
    n_veh, room, n_sub = tr.n, pl.n_veh, cfg.planner.substeps
    ehl, ehw, m = 0.5 * cfg.vehicle.length_m, 0.5 * cfg.vehicle.width_m, cfg.traffic.margin_m
    x0, y0, yaw0 = (float(getattr(pl.nodes, k).numpy()[0]) for k in ("x", "y", "yaw"))
    poses, near = pl.inp.veh_pose.numpy(), pl.inp.veh_near.numpy()
    rng = np.random.default_rng(11)
    n = 300  # half of them anywhere in the ranges, half as on a highway (15 to 30 m/s, wheel within 0.02 rad)
    t = np.stack(
        [
            x0 + rng.uniform(0, 60, n),
            y0 + rng.uniform(-4, 4, n),
            yaw0 + rng.uniform(-0.2, 0.2, n),
            rng.uniform(0, 30, n),
            rng.uniform(-6, 3, n),
            rng.uniform(-0.3, 0.3, n),
        ],
        axis=1,
    )
    h = n // 2
    t[h:, 1] = y0 + rng.uniform(-1, 1, n - h)
    t[h:, 2] = yaw0 + rng.uniform(-0.02, 0.02, n - h)
    t[h:, 3] = rng.uniform(15, 30, n - h)
    t[h:, 4] = rng.uniform(-2, 2, n - h)
    t[h:, 5] = rng.uniform(-0.02, 0.02, n - h)
    left = kept = 0
    for layer in (0, 2):
        out = wp.zeros(n, dtype=int, device="cpu")
        box = wp.zeros(n, dtype=wp.vec4, device="cpu")
        wp.launch(
            _masks,
            dim=n,
            inputs=[wp.array(t.astype(np.float32).ravel(), device="cpu"), layer, pl.inp, pl.params, out, box],
            device="cpu",
        )
        masks = out.numpy().astype(np.int64) & 0xFFFFFFFF
        for j, (a_lo, a_hi, d_lo, d_hi) in enumerate(box.numpy().astype(float)):
            st = dict(zip(("x", "y", "yaw", "v", "a", "delta"), t[j], strict=True))
            ends = [(a, d) for a in (a_lo, a_hi) for d in (d_lo, d_hi)]
            ends += list(zip(rng.uniform(a_lo, a_hi, 2), rng.uniform(d_lo, d_hi, 2), strict=True))
            paths = [
                integrate_transition(st, a1, d1, cfg.planner.transition_s, n_sub, cfg.vehicle.wheelbase_m)
                for a1, d1 in ends
            ]
            for i in range(min(n_veh, 32)):
                if (masks[j] >> i) & 1:
                    kept += j >= h
                    continue
                left += j >= h
                hl, hw = tr.sizes[i, L.V_HALF_LENGTH], tr.sizes[i, L.V_HALF_WIDTH]
                for k in range(n_sub):
                    row = (layer * n_sub + k) * room + i
                    if near[row, 2] < 0:
                        continue
                    q = poses[row]
                    for path in paths:
                        x, y, yaw = path["x"][k + 1], path["y"][k + 1], path["yaw"][k + 1]
                        c, s_ = math.cos(yaw), math.sin(yaw)
                        lat = -(q[0] - x) * s_ + (q[1] - y) * c
                        assert abs(lat) >= ehw + hw + cfg.traffic.corridor_m - 1e-3, (layer, j, i, k, lat)
                        grow = m + 1e-3
                        hit = boxes_overlap(
                            x, y, c, s_, ehl + grow, ehw + grow, q[0], q[1], q[2], q[3], hl + grow, hw + grow
                        )
                        assert not hit, (layer, j, i, k)
    assert left > 0.25 * (left + kept) and kept > 0


def test_boxes_overlap_is_exact_against_sampled_points():
    """The separating-axis test agrees with a dense point test wherever the boxes overlap or stay apart by more
    than the sampling step."""
    rng = np.random.default_rng(1)
    u = np.linspace(-1, 1, 41)
    grid = np.stack(np.meshgrid(u, u), -1).reshape(-1, 2)
    agree = 0
    for _ in range(300):
        a = (0.0, 0.0, rng.uniform(0, 2 * np.pi), rng.uniform(1, 3), rng.uniform(0.5, 1.2))
        b = (rng.uniform(-6, 6), rng.uniform(-6, 6), rng.uniform(0, 2 * np.pi), rng.uniform(1, 3), rng.uniform(0.5, 1))

        def pts(x, y, yaw, hl, hw):
            c, s = np.cos(yaw), np.sin(yaw)
            p = grid * [hl, hw]
            return np.stack([x + p[:, 0] * c - p[:, 1] * s, y + p[:, 0] * s + p[:, 1] * c], 1)

        def inside(q, x, y, yaw, hl, hw):
            c, s = np.cos(yaw), np.sin(yaw)
            dx, dy = q[:, 0] - x, q[:, 1] - y
            return (np.abs(dx * c + dy * s) <= hl) & (np.abs(-dx * s + dy * c) <= hw)

        sampled = inside(pts(*a), *b).any() or inside(pts(*b), *a).any()
        sat = bool(
            boxes_overlap(
                a[0], a[1], np.cos(a[2]), np.sin(a[2]), a[3], a[4], b[0], b[1], np.cos(b[2]), np.sin(b[2]), *b[3:]
            )
        )
        grown = bool(
            boxes_overlap(
                a[0], a[1], np.cos(a[2]), np.sin(a[2]), a[3] + 0.1, a[4] + 0.1,
                b[0], b[1], np.cos(b[2]), np.sin(b[2]), b[3] + 0.1, b[4] + 0.1,
            )
        )  # fmt: skip
        assert not sampled or sat, "sampled points overlap, the test says apart"
        assert sat or not sampled
        if sat:
            assert grown
        agree += sat == sampled
    assert agree >= 290


def test_prediction_models():
    """log: the recorded track, constant velocity beyond its end, absent before its start; constant_velocity:
    from the pose at the cycle start."""
    t = np.array([0.0, 1.0, 2.0])
    cols = {"t": t, "x": [0.0, 10.0, 30.0], "y": [0.0, 0.0, 0.0], "yaw": [0.0, 0.0, 0.0], "v": [10.0, 15.0, 20.0]}
    veh = Vehicle("a", 4.0, 1.8, Odometry.from_columns(cols, "a"))
    p = predict(veh, np.array([-1.0, 1.5, 3.0]), 0.5, "log")
    assert p[0, 4] == 0 and p[1, 0] == pytest.approx(20.0) and p[2, 0] == pytest.approx(50.0)
    q = predict(veh, np.array([1.5, 3.0]), 1.0, "constant_velocity")
    assert q[0, 0] == pytest.approx(17.5) and q[1, 0] == pytest.approx(40.0)
    assert predict(veh, np.array([1.0]), -1.0, "constant_velocity")[0, 4] == 0


def test_scenario_vehicles_round_trip_and_bad_input(tmp_path, road):
    sc, _, _, start = road
    sc = replace(sc, vehicles=(along_lane("car-1", start, 20.0, 0.0, 5.0),))
    p = tmp_path / "s.json"
    write_scenario(sc, p)
    back = read_scenario(p)
    assert back.vehicles[0].id == "car-1" and back.vehicles[0].length_m == 4.5
    np.testing.assert_allclose(back.vehicles[0].track.x, sc.vehicles[0].track.x, atol=1e-4)
    # a track in a CSV file beside the scenario
    sc.vehicles[0].track.write_csv(tmp_path / "car.csv")
    d = scenario_to_dict(sc)
    d["vehicles"][0] = {"id": "car-1", "length_m": 4.5, "width_m": 1.8, "track_csv": "car.csv"}
    p.write_text(json.dumps(d))
    assert read_scenario(p).vehicles[0].track.t[-1] == sc.vehicles[0].track.t[-1]

    def bad(change, match):
        d = scenario_to_dict(sc)
        change(d["vehicles"][0])
        p.write_text(json.dumps(d))
        with pytest.raises(InputError, match=match) as e:
            read_scenario(p)
        assert "s.json" in str(e.value) and "\n" not in str(e.value)

    bad(lambda v: v["track"]["x"].__setitem__(3, float("nan")), r"vehicles\[0\] \(car-1\)\.track.*(NaN|finite)")
    bad(lambda v: v["track"]["t"].__setitem__(3, 0.0), r"vehicles\[0\] \(car-1\)\.track: t: times are not sorted")
    bad(lambda v: v.__setitem__("length_m", 0.0), r"vehicles\[0\] \(car-1\)\.length_m.*out of range")
    bad(lambda v: v.__setitem__("width_m", "wide"), r"width_m.*finite number")
    bad(lambda v: v.pop("track"), r"needs 'track' columns or a 'track_csv' path")


def test_highway_traffic_and_its_driver():
    """The highway scenario: a lead car that slows and stops, streams in the other lanes; the synthetic human
    never overlaps a vehicle, keeps at least 0.8 s of headway and changes lanes."""
    sc = make("highway", 3, length_m=1000.0)
    assert len(sc.vehicles) > 10 and min(sc.vehicles[0].track.v) == 0.0
    d = sc.demonstrations[0].odometry
    cfg = Config()
    heads, lateral = [], []
    base = sc.lanes[0].centerline[0]
    yaw = math.atan2(*(sc.lanes[0].centerline[-1] - base)[::-1])
    for t in np.arange(d.t[0], d.t[-1], 0.5):
        s = d.at(t)
        pose = {k: float(s[k][0]) for k in ("x", "y", "yaw", "v")}
        assert not overlapping_at(sc.vehicles, pose, t, cfg)
        heads.append(gaps(sc.vehicles, pose, t, cfg)[1])
        lateral.append(-(pose["x"] - base[0]) * math.sin(yaw) + (pose["y"] - base[1]) * math.cos(yaw))
    assert min(heads) > 0.8
    lanes = np.round(np.asarray(lateral) / 3.5)
    assert np.count_nonzero(np.diff(lanes)) >= 1


def test_record_leaves_out_the_own_car_and_cycles_that_start_overlapping(tmp_path, road):
    """Log replay: a vehicle of the demonstration's id is its own car (left out); a vehicle on the recorded
    car's start makes that cycle one without demonstration, counted and reported."""
    from drive_irl.irl.buffer import read_buffer
    from drive_irl.irl.record import record

    sc, demo, _, _ = road
    s = demo.odometry.at(2.0)
    start = {k: float(s[k][0]) for k in L.STATE_KEYS}
    own = Vehicle(demo.id, 4.8, 1.9, demo.odometry)
    # a car crossing the road at 30 m/s through the recorded car's position at t = 2 s
    c, sn = math.cos(start["yaw"]), math.sin(start["yaw"])
    tt = np.array([1.9, 2.0, 2.1])
    lat = 30.0 * (tt - 2.0)
    cols = {"t": tt, "x": start["x"] - sn * lat, "y": start["y"] + c * lat, "yaw": np.full(3, start["yaw"] + np.pi / 2)}
    crosser = Vehicle("crosser", 4.5, 1.8, Odometry.from_columns({**cols, "v": np.full(3, 30.0)}, "crosser"))
    sc = replace(sc, vehicles=(own, crosser))
    cfg = replace(small_config(), traffic=TrafficConfig())
    out = tmp_path / "b.h5"
    st = record([(sc, None)], cfg, load_weights(configs_dir() / "weights" / "expert.toml"), str(out), max_cycles=14)
    b = read_buffer(out)
    starts = [dict(zip(L.STATE_KEYS, row, strict=True)) for row in b.start_state]
    hit = np.array(
        [bool(overlapping_at(sc.vehicles, s_, t, cfg, exclude=demo.id)) for s_, t in zip(starts, b.t, strict=True)]
    )
    assert st.overlaps == hit.sum() >= 1 and b.n_cycles == 14
    assert np.all(b.demo_count[hit] == 0)
    assert np.all(b.demo_count[b.t > 2.3] > 0), "the own car must not count as traffic"


def test_contact_check_of_a_driven_policy_matches_the_per_time_check(road):
    """``hits`` (the uploaded sub-step poses, vectorised) finds the same vehicles as the exact check at every
    sub-step time; ``evaluate`` counts contacts of the optimal policy (none with the expert behind a slower car)."""
    from drive_irl.irl.evaluate import evaluate, summarize
    from drive_irl.world.traffic import hits, substep_times

    sc, demo, t0, start = road
    cfg = replace(small_config(), traffic=TrafficConfig())
    vehicles = (
        along_lane("lead", start, 14.0, 0.0, start["v"] - 6.0, t0=t0),
        along_lane("side", start, 5.0, 3.6, start["v"], t0=t0),
        along_lane("behind", start, -20.0, 0.0, start["v"] + 6.0, t0=t0),
    )
    inputs = traffic_inputs(vehicles, start, t0, cfg)
    times = substep_times(t0, cfg)
    for lateral, speed in ((0.0, start["v"]), (3.6, start["v"] - 2.0), (0.0, 0.0), (-3.6, start["v"])):
        c, s = math.cos(start["yaw"]), math.sin(start["yaw"])
        along = speed * (times - t0)
        ego = {
            "x": start["x"] + c * along - s * lateral,
            "y": start["y"] + s * along + c * lateral,
            "yaw": np.full(len(times), start["yaw"]),
        }
        exact = set()
        for i, t in enumerate(times):
            pose = {k: float(ego[k][i]) for k in ego}
            exact |= set(overlapping_at(vehicles, pose, float(t), cfg))
        collided, rear = hits(ego, inputs, cfg)
        assert sorted(collided + rear) == sorted(exact)
        assert "behind" not in collided, "a replayed follower running into the ego is no collision of the ego"
        if lateral == 0.0:
            assert exact, "driving on into a slower car ahead (or standing before a faster one) must touch it"
    res = evaluate(
        [(replace(sc, vehicles=vehicles[:1]), None)],
        cfg,
        {"expert": load_weights(configs_dir() / "weights" / "expert.toml")},
        None,
        max_cycles=3,
    )
    s = summarize(res)["reward_functions"]["expert"]
    assert s["cycles"] == 3 and s["vehicle_collision_cycles"] == 0 and "follower_contact_cycles" in s


def test_the_vehicle_index_passes_over_only_vehicles_out_of_reach():
    """traffic_inputs and overlapping_at with a VehicleIndex give what they give without, at random egos and times
    over a highway with many vehicles (and near vehicles' track ends, where log replay extrapolates)."""
    from drive_irl.world.traffic import VehicleIndex

    sc = make("highway", 4, length_m=800.0)
    cfg = Config()
    index = VehicleIndex(sc.vehicles, cfg.planner.horizon_s)
    rng = np.random.default_rng(3)
    d = sc.demonstrations[0]
    ends = [float(v.track.t[-1]) for v in sc.vehicles]
    seen, kept = 0, []
    for t in [*rng.uniform(d.odometry.t[0], d.odometry.t[-1], 30), *rng.choice(ends, 10)]:
        s = d.odometry.at(min(max(t, d.odometry.t[0]), d.odometry.t[-1]))
        ego = {k: float(s[k][0]) for k in L.STATE_KEYS}
        ego["x"] += rng.uniform(-30, 30)
        a = traffic_inputs(sc.vehicles, ego, t, cfg)
        b = traffic_inputs(sc.vehicles, ego, t, cfg, index=index)
        assert a.ids == b.ids
        for k in ("sizes", "poses", "speeds"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
        seen += a.n
        for v in sc.vehicles[:: max(1, len(sc.vehicles) // 8)]:  # egos right on a vehicle: overlaps found
            q = predict(v, np.array([t]), t, "log")[0]
            if q[4] > 0:
                at = {"x": q[0] + rng.uniform(-2, 2), "y": q[1] + rng.uniform(-1, 1), "yaw": q[2]}
                over = overlapping_at(sc.vehicles, at, t, cfg)
                assert over and over == overlapping_at(sc.vehicles, at, t, cfg, index=index)
        near = index.near(ego["x"], ego["y"], t, t + cfg.planner.horizon_s, 100.0)
        assert set(a.ids) <= {sc.vehicles[i].id for i in near}
        kept.append(len(near) / len(sc.vehicles))
    assert seen > 100 and np.mean(kept) < 0.5, "the index passes over most of the road's vehicles"


def test_the_index_predicts_log_replay_as_predict_does_bit_for_bit():
    """Irregular tracks, times on samples, between them, before a track's start and beyond its end."""
    from drive_irl.world.traffic import VehicleIndex

    rng = np.random.default_rng(5)
    vehicles = []
    for i in range(6):
        t = np.cumsum(rng.uniform(0.05, 0.7, 40)) + rng.uniform(-5, 20)
        cols = {"t": t, "x": np.cumsum(rng.uniform(0, 3, 40)), "y": rng.normal(0, 0.3, 40).cumsum()}
        cols.update({"yaw": rng.normal(0, 0.05, 40).cumsum(), "v": rng.uniform(0, 25, 40)})
        vehicles.append(Vehicle(f"c{i}", 4.5, 1.8, Odometry.from_columns(cols, f"c{i}")))
    index = VehicleIndex(vehicles, 4.0)
    times = np.sort(np.concatenate([rng.uniform(-10, 60, 200), vehicles[2].track.t[::3], [vehicles[0].track.t[-1]]]))
    got = index.predict_log(np.arange(len(vehicles)), times)
    for i, v in enumerate(vehicles):
        np.testing.assert_array_equal(got[i], predict(v, times, 0.0, "log"))
    # poses_at of many times in one call, and the plan metrics fed with them, as one time at a time
    from drive_irl.world.traffic import poses_at

    cfg = Config()
    many = index.poses_at(times, exclude="c3")
    for k, t in enumerate(times[::10]):
        here = many[10 * k]
        assert [(v.id, *p) for v, *p in here] == [(v.id, *p) for v, *p in poses_at(vehicles, float(t), "c3")]
        src = vehicles[k % 6].track.at(np.clip(t, vehicles[k % 6].track.t[0], vehicles[k % 6].track.t[-1]))
        pose = {q: float(src[q][0]) + 0.7 for q in ("x", "y", "yaw", "v")}
        assert overlapping_at(vehicles, pose, float(t), cfg, "c3", here=here) == overlapping_at(
            vehicles, pose, float(t), cfg, "c3"
        )
        assert gaps(vehicles, pose, float(t), cfg, "c3", here=here) == gaps(vehicles, pose, float(t), cfg, "c3")
