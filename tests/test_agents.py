"""Reactive other vehicles in closed-loop plan ([traffic] agents = "idm"): exact replay where nothing disturbs
them, car following behind the ego and behind one another, recovery, what the planner sees of them."""

import math
from dataclasses import replace

import numpy as np
import pytest

from drive_irl.config import Config, TrafficConfig, configs_dir, load_weights, random_weights
from drive_irl.planner_warp.mpc import drive_closed_loop, summarize
from drive_irl.planner_warp.planner import Planner
from drive_irl.world.agents import ReactiveTraffic
from drive_irl.world.generators import make
from drive_irl.world.maps import RoadMap
from drive_irl.world.odometry import Odometry
from drive_irl.world.scenario import Vehicle
from drive_irl.world.traffic import boxes_overlap, predict, traffic_inputs

from .conftest import small_config
from .test_traffic import along_lane

START = {"x": 0.0, "y": 0.0, "yaw": 0.0, "v": 0.0}
DT, SUB = 0.05, 4  # the sub-steps of one period


def _ego(x: float, v: float = 0.0, y: float = 0.0) -> dict[str, np.ndarray]:
    """The ego's executed period: standing (or driving at v) from x along the x axis."""
    t = DT * np.arange(SUB + 1)
    return {"t": t, "x": x + v * t, "y": np.full(SUB + 1, y), "yaw": np.zeros(SUB + 1), "v": np.full(SUB + 1, v)}


def _drive(tr: ReactiveTraffic, t: float, seconds: float, ego_x, ego_v: float = 0.0):
    """Advance the agents ``seconds`` from t beside an ego at ego_x(t); returns the end time and every sample."""
    samples = []
    for _ in range(int(round(seconds / (SUB * DT)))):
        x = ego_x(t)
        samples += [
            (t + DT * (k + 1), x + ego_v * DT * (k + 1), here) for k, here in enumerate(tr.advance(t, _ego(x, ego_v)))
        ]
        t += SUB * DT
    return t, samples


def test_vehicles_no_one_disturbs_drive_exactly_as_recorded():
    cars = [along_lane(f"c{i}", START, 10.0 * i, 3.5 * (i % 2), 8.0 + i) for i in range(4)]
    tr = ReactiveTraffic(cars, Config())
    t, samples = _drive(tr, 0.0, 6.0, lambda _t: -500.0)  # the ego far behind, in no one's way
    assert sum(len(h) for _, _, h in samples) == 4 * len(samples)
    for ag in tr.agents:  # at the times the agents were driven
        for ts, x, y, yaw, v in ag.rows:
            assert [x, y, yaw, v] == predict(ag.veh, np.array([ts]), ts, "log")[0, :4].tolist()
    assert all(ag.tau == 0.0 and ag.v is None for ag in tr.agents)
    assert tr.vehicles(t) == cars  # the planner sees the recordings themselves
    ego = {"x": -5.0, "y": 0.0, "yaw": 0.0, "v": 10.0}
    fast, plain = tr.inputs(ego, t), traffic_inputs(cars, ego, t, Config())
    assert (
        fast.ids == plain.ids and np.array_equal(fast.poses, plain.poses) and np.array_equal(fast.speeds, plain.speeds)
    )


def test_followers_stop_behind_a_standing_ego_and_behind_one_another_then_recover():
    cfg = Config(traffic=TrafficConfig(agents="idm"))
    f1 = along_lane("f1", START, 0.0, 0.0, 12.0)
    f2 = along_lane("f2", START, -15.0, 0.0, 12.0)
    side = along_lane("side", START, 0.0, 3.5, 12.0)  # beside, in the next lane
    tr = ReactiveTraffic([f1, f2, side], cfg, exclude="ego")
    ego_x = 80.0
    t, samples = _drive(tr, 0.0, 14.0, lambda _t: ego_x)
    ag = {a.veh.id: a for a in tr.agents}
    hl = 0.5 * cfg.vehicle.length_m
    for _ts, ex, here in samples:  # no two bodies ever overlap
        boxes = [(ex, 0.0, 0.0, hl, 0.5 * cfg.vehicle.width_m)] + [(x, y, yaw, 2.25, 0.9) for _, x, y, yaw, _ in here]
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                (ax, ay, ayaw, ahl, ahw), (bx, by, byaw, bhl, bhw) = boxes[i], boxes[j]
                c1, s1, c2, s2 = math.cos(ayaw), math.sin(ayaw), math.cos(byaw), math.sin(byaw)
                assert not boxes_overlap(ax, ay, c1, s1, ahl, ahw, bx, by, c2, s2, bhl, bhw)
    last = {veh.id: (x, v) for veh, x, _, _, v in samples[-1][2]}
    gap1 = ego_x - hl - last["f1"][0] - 2.25
    gap2 = last["f1"][0] - 2.25 - last["f2"][0] - 2.25
    assert last["f1"][1] < 0.05 and last["f2"][1] < 0.05  # both stand
    assert cfg.traffic.agent_min_gap_m * 0.5 < gap1 < cfg.traffic.agent_min_gap_m * 3
    assert 0.0 < gap2 < 15.0
    assert ag["f1"].tau > 5.0 and ag["f2"].tau > 5.0  # f2 closes up behind f1: less delayed, nearer than recorded
    assert ag["side"].tau == 0.0 and ag["side"].v is None  # the next lane replays undisturbed
    # what the planner sees of a standing agent: it stands over the horizon
    seen = {v.id: v for v in tr.vehicles(t)}["f1"]
    p = predict(seen, t + np.linspace(0.0, cfg.planner.horizon_s, 9), t, "log")
    assert np.ptp(p[:, 0]) < 1e-6 and np.all(p[:, 3] == last["f1"][1])
    # the ego drives off: the followers accelerate back to their recording's speed and replay it, as late as
    # they now are
    tau1 = ag["f1"].tau
    t, samples = _drive(tr, t, 20.0, lambda s: ego_x + 20.0 * (s - 14.0), ego_v=20.0)
    assert ag["f1"].v is None and ag["f2"].v is None
    assert tau1 < ag["f1"].tau < tau1 + 12.0 / cfg.traffic.agent_accel_mps2  # it lost time speeding up again
    taus = [a.tau for a in tr.agents]
    t, samples = _drive(tr, t, 10.0, lambda s: ego_x + 20.0 * (s - 14.0), ego_v=20.0)
    assert [a.tau for a in tr.agents] == taus  # replaying, late by what it lost
    last = {veh.id: v for veh, _, _, _, v in samples[-1][2]}
    assert last["f1"] == pytest.approx(12.0) and last["f2"] == pytest.approx(12.0)
    driven = {v.id: v for v in tr.driven()}
    assert driven["f1"].track.t[0] == 0.0 and driven["f1"].track.t[-1] == pytest.approx(t)
    assert np.all(np.diff(driven["f1"].track.t) > 0)


def _on_path(vid: str, od: Odometry, ahead: float, v: float) -> Vehicle:
    """A car on the human's path, ``ahead`` [m] of its start (behind where negative, straight on before the
    path's start), at constant speed v."""
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(od.x), np.diff(od.y)))])
    t = np.arange(0.0, 40.0, 0.5)
    s = ahead + v * t
    back = np.minimum(s, 0.0)
    x = np.interp(s, arc, od.x) + back * math.cos(od.yaw[0])
    y = np.interp(s, arc, od.y) + back * math.sin(od.yaw[0])
    yaw = np.interp(s, arc, od.yaw)
    return Vehicle(vid, 4.5, 1.8, Odometry.from_columns({"t": t, "x": x, "y": y, "yaw": yaw, "v": np.full(len(t), v)}))


def test_closed_loop_a_follower_that_reacts_does_not_run_into_an_ego_that_slows_down():
    """Behind a slow car, between it and a faster follower: replayed, the follower runs into the ego; as an
    agent it slows down behind it."""
    sc = make("straight", 0, length_m=400.0, lanes=1)  # one lane: no way past the slow car
    od = sc.demonstrations[0].odometry
    lead = _on_path("lead", od, 50.0, 12.0)
    follower = _on_path("follower", od, -16.0, float(od.v[0]))  # at the human's speed, 19.8 m/s
    sc = replace(sc, vehicles=(lead, follower))
    weights = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    out = {}
    for agents in ("log", "idm"):
        base = small_config()
        cfg = replace(base, traffic=replace(base.traffic, agents=agents, ignore_followers=False))
        fmap = RoadMap(sc, cfg.features)
        res = drive_closed_loop(sc, fmap, cfg, weights, Planner(cfg, fmap, sc.stop_lines, "cpu"), cycles=60)
        out[agents] = summarize(res, cfg, "cpu")
    assert out["log"]["vehicle_collision_cycles"] > 0
    assert out["idm"]["vehicle_collision_cycles"] == 0
    assert out["idm"]["agents_held_back"] >= 1 and out["idm"]["max_agent_delay_s"] > 0.5
    assert out["idm"]["fallback_cycles"] < out["log"]["fallback_cycles"]  # boxed in, it found no valid policy
    assert out["log"]["agents"] == "log" and "agents_held_back" not in out["log"]


def test_the_agent_model_and_plans_demonstration_are_checked(tmp_path, capsys):
    from drive_irl.config import load_config
    from drive_irl.errors import ConfigError
    from drive_irl.world.scenario import write_scenario

    from .conftest import run_cli

    bad = tmp_path / "agents.toml"
    bad.write_text('[traffic]\nagents = "reactive"\n')
    with pytest.raises(ConfigError, match="'reactive' is not one of log, idm"):
        load_config(bad)
    f = tmp_path / "s.json"
    write_scenario(make("straight", 0, length_m=200.0, lanes=1), f)
    code, _out, err = run_cli(["plan", "--scenario", f, "--demo", "nobody", "--out", tmp_path / "o"], capsys)
    assert code == 1 and "--demo: no demonstration 'nobody'" in err and "Traceback" not in err


def test_plan_writes_the_vehicles_where_they_drove(tmp_path, capsys):
    import json

    from drive_irl.world.scenario import read_scenario, write_scenario

    from .conftest import run_cli

    sc = make("straight", 0, length_m=400.0, lanes=1)
    od = sc.demonstrations[0].odometry
    sc = replace(sc, vehicles=(_on_path("lead", od, 50.0, 12.0), _on_path("follower", od, -16.0, float(od.v[0]))))
    f = tmp_path / "s.json"
    write_scenario(sc, f)
    cfgp = tmp_path / "p.toml"
    cfgp.write_text('[planner]\nbudget = 64\nactions_lon = 4\nactions_lat = 4\n[traffic]\nagents = "idm"\n')
    code, out, err = run_cli(
        ["plan", "--scenario", f, "--cycles", "30", "--config", cfgp, "--out", tmp_path / "o"], capsys
    )
    assert code == 0, err
    assert "vehicles held back" in out
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())["summary"]
    assert m["agents"] == "idm" and m["agents_held_back"] >= 1
    drove = {v.id: v.track for v in read_scenario(tmp_path / "o" / "scenario.json").vehicles}
    rec = {v.id: v.track for v in sc.vehicles}
    assert drove["follower"].t[0] == 0.0 and drove["follower"].t[-1] == pytest.approx(30 * 0.2)
    x_rec = np.interp(drove["follower"].t[-1], rec["follower"].t, rec["follower"].x)
    assert abs(drove["follower"].x[-1] - x_rec) > 5.0  # held back behind the ego, not where it was recorded


def test_an_agent_that_waits_where_its_recording_waited_falls_no_further_behind():
    """Queued close behind a standing ego while its recording stands too: no delay until its recording drives on."""
    t = np.arange(0.0, 30.0, 0.5)
    x = np.where(t < 10.0, 0.0, 5.0 * (t - 10.0))
    cols = {"t": t, "x": x, "y": np.zeros(len(t)), "yaw": np.zeros(len(t)), "v": np.where(t < 10.0, 0.0, 5.0)}
    q = Vehicle("queued", 4.5, 1.8, Odometry.from_columns(cols))
    tr = ReactiveTraffic([q], Config())
    ego_x = 2.25 + 2.5 + 0.5 * Config().vehicle.length_m  # 2.5 m ahead, bumper to bumper
    t_end, _ = _drive(tr, 0.0, 9.6, lambda _t: ego_x)
    ag = tr.agents[0]
    assert ag.v is not None and ag.tau == 0.0  # held (the ego is close), yet where its recording is
    t_end, samples = _drive(tr, t_end, 5.0, lambda _t: ego_x)
    gap = ego_x - 0.5 * Config().vehicle.length_m - samples[-1][2][0][1] - 2.25
    assert ag.tau > 4.0 and Config().traffic.agent_min_gap_m - 0.1 < gap < 2.5  # it closes up to the standstill gap


def test_closed_loop_evaluation_scores_a_drive_against_the_human(tmp_path, capsys):
    """A "human" that is the planner itself under the expert weights: driven again under them, the closed-loop
    evaluation finds it where the human was (0 m); a random reward drives elsewhere. The CLI writes a row per
    (demonstration, reward)."""
    import csv
    import json

    from drive_irl.irl.closed_loop import DRIVE_KEYS
    from drive_irl.world.scenario import Demonstration, write_scenario

    from .conftest import run_cli

    sc = make("straight", 0, length_m=300.0, lanes=1)
    cfg = small_config()
    weights = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    fmap = RoadMap(sc, cfg.features)
    res = drive_closed_loop(sc, fmap, cfg, weights, Planner(cfg, fmap, sc.stop_lines, "cpu"), cycles=20)
    tr = res.trajectory()
    cols = dict(zip(("t", "x", "y", "yaw", "v", "a", "delta"), tr.T, strict=True))
    planner_drive = Demonstration("planner", Odometry.from_columns(cols), "planner")
    sc = replace(sc, demonstrations=(planner_drive,))
    f = tmp_path / "s.json"
    write_scenario(sc, f)
    cfgp = tmp_path / "p.toml"
    cfgp.write_text("[planner]\nbudget = 64\nactions_lon = 4\nactions_lat = 4\nhorizon_steps = 4\nsubsteps = 5\n")
    args = ["evaluate", "--closed-loop", "--scenario", f, "--config", cfgp, "--weights", "expert"]
    code, out, err = run_cli([*args, "--weights", "random_7", "--out", tmp_path / "o"], capsys)
    assert code == 0, err
    rows = list(csv.DictReader(open(tmp_path / "o" / "per_drive.csv")))
    assert [r["reward"] for r in rows] == ["expert", "random_7"] and list(rows[0]) == list(DRIVE_KEYS)
    by = {r["reward"]: r for r in rows}
    assert float(by["expert"]["max_distance_m"]) < 1e-3 and float(by["expert"]["seconds"]) > 3.5
    assert float(by["random_7"]["mean_distance_m"]) > 0.05
    shortest = min(float(r["seconds"]) for r in rows)  # both scored over the time both drove too
    assert all(abs(float(r["common_seconds"]) - shortest) < 1e-3 for r in rows)
    assert float(by["expert"]["common_mean_distance_m"]) < 1e-3
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["kind"] == "closed-loop" and s["reward_functions"]["expert"]["drives"] == 1 and s["left_out"] == []
    # a recorded car that starts overlapping another vehicle is left out, as playback leaves out such cycles
    from drive_irl.irl.closed_loop import evaluate_closed_loop

    od = planner_drive.odometry
    on_it = along_lane("on_it", {"x": od.x[0], "y": od.y[0], "yaw": od.yaw[0]}, 1.0, 0.0, 0.0)
    rows, left_out = evaluate_closed_loop(
        [(replace(sc, vehicles=(on_it,)), None)],
        cfg,
        {"expert": load_weights(configs_dir() / "weights" / "expert.toml")},
    )
    assert rows == [] and left_out == [f"{sc.id}/planner"]
    assert "expert: 1 drives" in out
    code, _out, err = run_cli([*args, "--stride", "2", "--out", tmp_path / "p"], capsys)
    assert code == 1 and "--stride: closed-loop drives keep no frames and plan every period" in err


def test_closed_loop_drives_stop_at_the_lines_the_other_cars_imply():
    """A car in the next lane waits at the head of its lane with nothing ahead: given the signals, the closed-loop
    drive stops before the line it implies while the car waits; without them it drives through."""
    from drive_irl.planner_warp.stop_lines import cycle_stop_lines
    from drive_irl.world.signals import SignalEvidence

    from .test_signals import stopping

    sc = make("straight", 0, length_m=400.0)
    lane = min(sc.lanes, key=lambda ln: ln.cost).centerline
    o, d = lane[0], (lane[1] - lane[0]) / np.hypot(*(lane[1] - lane[0]))
    side = np.array([-d[1], d[0]])
    b = stopping("B", 0.0, 100.0, 8.0, 20.0).track  # along +x: stands with its front at 100 m from 8 to 20 s
    xy = o + np.outer(b.x, d) + np.outer(np.full(len(b.x), 3.5), side)
    yaw = np.full(len(b.x), math.atan2(d[1], d[0]))
    waiting = Vehicle(
        "B", 4.5, 1.8, Odometry.from_columns({"t": b.t, "x": xy[:, 0], "y": xy[:, 1], "yaw": yaw, "v": b.v})
    )
    sc = replace(sc, vehicles=(waiting,))
    cfg = small_config()
    weights = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    fmap = RoadMap(sc, cfg.features)
    ev = SignalEvidence(sc.vehicles, cfg.traffic)
    start = {k: float(v) for k, v in zip(("x", "y", "yaw", "v", "a", "delta"), (*o, yaw[0], 15.0, 0, 0), strict=True)}
    assert len(cycle_stop_lines(ev, "ego", {**start, "x": o[0] + 70 * d[0], "y": o[1] + 70 * d[1]}, 3.0, cfg)) == 1
    along = {}
    for name, signals, extra in (("with", ev, cfg.traffic.max_stop_lines), ("without", None, 0)):
        planner = Planner(cfg, fmap, sc.stop_lines, "cpu", extra_stops=extra)
        res = drive_closed_loop(sc, fmap, cfg, weights, planner, cycles=60, signals=signals)
        tr = res.trajectory()
        waits = tr[:, 0] < 19.0
        along[name] = float(np.max((tr[waits, 1:3] - o) @ d))
    line = 100.5  # B's front bumper at 100 m, the line half a metre ahead (as inferred: within a few cm)
    assert along["with"] < line + 0.1 and along["without"] > line + 50.0, along  # the ego's centre stays behind it


def test_drives_of_one_demonstration_are_also_scored_over_the_time_all_of_them_drove():
    """A drive that ends sooner (at the end of the road) sets the span every reward of that demonstration is
    also scored over; each drive's own figures stay as they are."""
    from drive_irl.irl.closed_loop import DRIVE_KEYS, common_span

    base = {k: 0 for k in DRIVE_KEYS}
    long = {**base, "reward": "a", "_t": np.array([0.0, 1.0, 2.0, 3.0]), "_d": np.array([0.0, 1.0, 2.0, 3.0])}
    short = {**base, "reward": "b", "_t": np.array([0.0, 0.5, 1.0]), "_d": np.array([5.0, 5.0, 5.0])}
    a, b = common_span([long, short])
    assert list(a) == list(DRIVE_KEYS) and a["reward"] == "a" and b["reward"] == "b"
    assert a["common_seconds"] == b["common_seconds"] == 1.0
    assert a["common_mean_distance_m"] == 0.5 and b["common_mean_distance_m"] == 5.0


def test_an_interrupted_closed_loop_evaluation_keeps_the_demonstrations_every_reward_finished(
    tmp_path, capsys, monkeypatch
):
    """Ctrl-C during the third drive (the second demonstration's first reward): per_drive.csv and summary.json
    hold the first demonstration's two drives, the summary says it was interrupted, the exit status is 130."""
    import csv
    import json

    import drive_irl.irl.closed_loop as cl
    from drive_irl.world.scenario import write_scenario

    from .conftest import run_cli

    sc = make("straight", 0, length_m=300.0, lanes=2)
    d0 = sc.demonstrations[0]
    second = replace(d0, id="again")
    f = tmp_path / "s.json"
    write_scenario(replace(sc, demonstrations=(d0, second)), f)
    cfgp = tmp_path / "p.toml"
    cfgp.write_text("[planner]\nbudget = 64\nactions_lon = 4\nactions_lat = 4\nhorizon_steps = 4\nsubsteps = 5\n")
    real, calls = cl.drive_against_human, []

    def drive(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(cl, "drive_against_human", drive)
    args = ["evaluate", "--closed-loop", "--scenario", f, "--config", cfgp, "--max-cycles", "4"]
    code, _out, err = run_cli([*args, "--weights", "expert", "--weights", "random_7", "--out", tmp_path / "o"], capsys)
    assert code == 130 and "holds the drives of the 1 demonstration(s) every reward finished" in err
    rows = list(csv.DictReader(open(tmp_path / "o" / "per_drive.csv")))
    assert [(r["demonstration"], r["reward"]) for r in rows] == [(d0.id, "expert"), (d0.id, "random_7")]
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["interrupted"] is True and s["reward_functions"]["expert"]["drives"] == 1
    assert "Traceback" not in err


def test_closed_loop_drives_in_threads_are_the_drives_of_one_planner():
    """evaluate_closed_loop on the CPU with two planners in threads (drives handed to whichever is free): the
    same rows, in the same order, as with one planner; among cars that react."""
    from drive_irl.irl.closed_loop import evaluate_closed_loop

    sc = make("highway", 3, length_m=500.0)
    d0 = sc.demonstrations[0]
    sc = replace(sc, demonstrations=(d0, replace(d0, id="again")))
    cfg = small_config(horizon_steps=4, substeps=5)
    cfg = replace(cfg, traffic=replace(cfg.traffic, agents="idm"))
    ws = {"expert": load_weights(configs_dir() / "weights" / "expert.toml"), "random_7": random_weights(7)}
    one, _ = evaluate_closed_loop([(sc, None)], cfg, ws, max_cycles=6, threads=1)
    two, _ = evaluate_closed_loop([(sc, None)], cfg, ws, max_cycles=6, threads=2)
    assert len(one) == 4 and one == two
