"""Stop lines inferred from the recorded traffic (world/signals.py): which stops make a line, where and when it is
red, that a cycle's own car never shapes its lines, and that the planner keeps every policy short of one."""

from dataclasses import replace

import numpy as np
import pytest

from drive_irl import layout as L
from drive_irl.config import TrafficConfig, configs_dir, load_weights
from drive_irl.planner_warp.planner import CycleRequest, Planner
from drive_irl.planner_warp.reference import plan_reference
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize
from drive_irl.world.odometry import Odometry
from drive_irl.world.scenario import Vehicle
from drive_irl.world.signals import SignalEvidence

from .conftest import DEVICES, small_config
from .test_planner import assert_same_policy_set

EXPERT = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
DECEL, V0, LENGTH = 2.0, 10.0, 4.5
# a car stands while slower than stop_speed_mps: its stop starts and ends within 0.25 s (and 6 cm) of the profile's


def stopping(vid: str, y: float, front: float, t_stop: float, t_go: float) -> Vehicle:
    """A car along +x at lateral y that brakes at DECEL from V0 to stand with its front bumper at ``front`` from
    t_stop until t_go, then drives off at DECEL."""
    t = np.round(np.arange(0.0, 30.0, 0.1), 1)
    brake = V0 / DECEL
    x = np.where(
        t < t_stop - brake,
        front - 0.5 * DECEL * brake**2 - V0 * (t_stop - brake - t),
        np.where(
            t < t_stop, front - 0.5 * DECEL * (t_stop - t) ** 2, front + 0.5 * DECEL * np.maximum(t - t_go, 0) ** 2
        ),
    )
    v = np.where(t < t_stop - brake, V0, np.where(t < t_stop, DECEL * (t_stop - t), DECEL * np.maximum(t - t_go, 0)))
    cols = {"t": t, "x": x - 0.5 * LENGTH, "y": np.full(len(t), y), "yaw": np.zeros(len(t)), "v": v}
    return Vehicle(vid, LENGTH, 1.8, Odometry.from_columns(cols, vid))


def passing(vid: str, y: float, x_at: float, t_at: float) -> Vehicle:
    """A car along +x at lateral y at V0 whose front bumper is at x_at at t_at."""
    t = np.round(np.arange(0.0, 30.0, 0.1), 1)
    cols = {"t": t, "x": x_at - 0.5 * LENGTH + V0 * (t - t_at), "y": np.full(len(t), y), "yaw": np.zeros(len(t))}
    return Vehicle(vid, LENGTH, 1.8, Odometry.from_columns({**cols, "v": np.full(len(t), V0)}, vid))


def junction_cars(dy: float = 0.0) -> tuple[Vehicle, ...]:
    """Three lanes towards a line at x = 100: A and B stop at the head of lanes y = 0 and 3.5 (A drives off
    first), C queues behind A, D passes in lane y = 6 while they wait, E passed in A's lane before either
    stopped."""
    return (
        stopping("A", dy, 100.0, 8.0, 20.0),
        stopping("B", dy + 3.5, 100.2, 9.0, 22.0),
        stopping("C", dy, 93.0, 10.0, 21.5),
        passing("D", dy + 6.0, 100.5, 12.0),
        passing("E", dy, 100.5, 0.5),
    )


@pytest.fixture(scope="module")
def junction():
    cars = junction_cars()
    return cars, SignalEvidence(cars, TrafficConfig())


def by_source(ev: SignalEvidence, exclude):
    rows = ev.lines(exclude, 0.0, 30.0)
    heads = [h for h in ev.stops if h.source != exclude]
    return {h.source: r for h, r in zip(heads, rows, strict=True)}


def test_heads_of_queues_make_lines_red_while_they_wait(junction):
    _, ev = junction
    rows = by_source(ev, None)
    assert set(rows) == {"A", "B"}, "C waits behind A: not the head of its queue"
    x, y, c, s, half, red0, red1 = rows["A"]
    assert (c, s) == (1.0, 0.0) and x == pytest.approx(100.5, abs=0.25)
    # from half a second after E crossed in A's lane (later than 8 s before the stop) until A drives off
    assert (red0, red1) == (pytest.approx(1.0, abs=0.25), pytest.approx(20.0, abs=0.25))
    # across: from 6 m right of A (the widest) to 1 m short of where D crossed while red (y = 6)
    assert (y - half, y + half) == (pytest.approx(-6.0, abs=0.25), pytest.approx(5.0, abs=0.25))
    x, y, c, s, half, red0, red1 = rows["B"]
    assert (red0, red1) == (pytest.approx(1.0, abs=0.25), pytest.approx(22.0, abs=0.25))
    assert y + half == pytest.approx(3.5 + 1.6, abs=0.25), "D crossed 2.5 m left of B: the line keeps B's own lane only"
    assert y - half == pytest.approx(0.0 + 1.0, abs=0.25), "A drove off while B waited: 1 m short of where A crossed"


def test_a_cycles_own_car_never_shapes_its_lines(junction):
    """For A's cycles: A's stop is gone and its crossing does not shorten B's line, which then covers A's lane;
    C, which stopped behind A, makes no line. For E's: E's crossing does not start A's red later."""
    _, ev = junction
    rows = by_source(ev, "A")
    assert set(rows) == {"B"}, "C's stop is explained by A"
    x, y, _, _, half, _, red1 = rows["B"]
    assert y - half == pytest.approx(3.5 - 6.0, abs=0.25) and red1 == pytest.approx(22.0, abs=0.25), (
        "B's line is red across A's lane"
    )
    red0 = by_source(ev, "E")["A"][5]
    assert red0 == pytest.approx(8.0 - TrafficConfig().stop_lookback_s, abs=0.25), (
        "E crossed A's line at 0.5 s: ignored"
    )


def test_lines_ahead_nearest_first_within_reach_and_time(junction):
    _, ev = junction
    got = ev.lines("D", 0.0, 30.0, at=(50.0, 2.0, 0.0), reach=60.0)
    assert [r[0] for r in got] == pytest.approx([100.5, 100.7], abs=0.25), "nearest first"
    assert len(ev.lines("D", 0.0, 30.0, at=(50.0, 2.0, 0.0), reach=60.0, limit=1)) == 1
    assert len(ev.lines("D", 0.0, 30.0, at=(50.0, 2.0, 0.0), reach=50.6)) == 1, "B's line is beyond the reach"
    assert len(ev.lines("D", 0.0, 30.0, at=(101.0, 0.0, 0.0))) == 0, "both lie behind"
    assert len(ev.lines("D", 0.0, 30.0, at=(50.0, 2.0, np.pi))) == 0, "for the other direction of travel"
    assert len(ev.lines("D", 0.0, 30.0, at=(95.0, 2.0, 0.5 * np.pi))) == 0, "for a crossing street"
    assert len(ev.lines("D", 20.5, 26.0)) == 1 and len(ev.lines("D", 22.5, 26.0)) == 0, "green again"
    assert len(SignalEvidence((), TrafficConfig()).stops) == 0


@pytest.mark.parametrize("device", DEVICES)
def test_a_cycles_own_lines_keep_every_policy_short_and_match_numpy(device):
    """A line red over the whole horizon 12.5 m ahead of a start at 6 m/s, given with the cycle (CycleRequest.stops): no
    policy ends beyond it, the planner's set equals the NumPy reference's, and the same cycle without it drives
    past."""
    cfg = small_config()
    sc = make("straight", 1, length_m=400.0)
    demo = sc.demonstrations[0]
    t0 = 5.0
    s = demo.odometry.at(t0)
    start = {**{k: float(s[k][0]) for k in L.STATE_KEYS}, "v": 6.0, "a": 0.0}
    c, sn = np.cos(start["yaw"]), np.sin(start["yaw"])
    line = np.array([[start["x"] + 12.5 * c, start["y"] + 12.5 * sn, c, sn, 6.0, 0.0, 60.0]])
    fmap = rasterize(sc, cfg.features)
    pl = Planner(cfg, fmap, sc.stop_lines, device, extra_stops=2)
    pl.set_batch([CycleRequest(start, EXPERT, t0, 3, demo.odometry, None, 0, line)])
    pl.run_cycle()
    ps = pl.read_policy_set(start)
    along = (ps.nodes["x"][-1, : ps.n] - line[0, 0]) * c + (ps.nodes["y"][-1, : ps.n] - line[0, 1]) * sn
    assert ps.n > 0 and np.all(along < 0)
    ref = plan_reference(cfg, fmap, sc.stop_lines, start, EXPERT, t0, 3, demo.odometry, stops=line)
    assert_same_policy_set(ps, ref)
    free = pl.plan(start, EXPERT, t0, 3, demo.odometry)
    assert np.any((free.nodes["x"][-1, : free.n] - line[0, 0]) * c > 0), "without the line some policy passes"
    with pytest.raises(ValueError, match="room for 2"):
        pl.set_batch([CycleRequest(start, EXPERT, t0, 3, demo.odometry, None, 0, np.repeat(line, 3, axis=0))])


def test_playback_gives_a_demonstration_the_lines_of_the_others():
    """In playback the cycle of A (a demonstration) gets B's line and not its own; with inference off none."""
    from drive_irl.irl.record import Playback
    from drive_irl.world.scenario import Demonstration

    sc = make("straight", 1, length_m=400.0)
    shifted = junction_cars(float(sc.demonstrations[0].odometry.y[0]))
    demo = Demonstration("A", shifted[0].track, "test")
    sc = replace(sc, vehicles=shifted, demonstrations=(demo,))
    cfg = small_config()
    req, _ = Playback(sc, cfg).request(demo, 4.0, 0, EXPERT)
    assert req.stops is not None and len(req.stops) == 1 and req.stops[0, 0] == pytest.approx(100.7, abs=0.25), "B's"
    off = replace(cfg, traffic=replace(cfg.traffic, infer_stop_lines=False))
    req, _ = Playback(sc, off).request(demo, 4.0, 0, EXPERT)
    assert req.stops is None


def test_a_line_red_at_the_start_that_cannot_be_stopped_for_is_driven_through():
    """As at a yellow light: a cycle does not get a line red at its start that it can no longer stop before
    (else no policy would be valid); one it can stop before, or that turns red later, it gets."""
    from drive_irl.planner_warp.stop_lines import stoppable

    cfg = small_config()
    line = np.array([[10.0, 0.0, 1.0, 0.0, 3.0, 0.0, 30.0], [10.0, 0.0, 1.0, 0.0, 3.0, 6.0, 30.0]])
    fast = {"x": 5.0, "y": 0.0, "yaw": 0.0, "v": 15.0, "a": 0.0}
    assert stoppable(line, fast, 5.0, cfg).tolist() == line[1:].tolist()
    assert stoppable(line, {**fast, "v": 2.0}, 5.0, cfg).tolist() == line.tolist()
    assert stoppable(line[:0], fast, 5.0, cfg).shape == (0, 7)


def test_each_slot_of_a_batch_keeps_its_own_lines():
    """Two cycles in one launch, one with a line and one without: each policy set is the one planned alone."""
    cfg = small_config()
    sc = make("straight", 1, length_m=400.0)
    demo = sc.demonstrations[0]
    s = demo.odometry.at(5.0)
    start = {**{k: float(s[k][0]) for k in L.STATE_KEYS}, "v": 6.0, "a": 0.0}
    c, sn = np.cos(start["yaw"]), np.sin(start["yaw"])
    line = np.array([[start["x"] + 12.5 * c, start["y"] + 12.5 * sn, c, sn, 6.0, 0.0, 60.0]])
    fmap = rasterize(sc, cfg.features)
    reqs = [CycleRequest(start, EXPERT, 5.0, 3, demo.odometry, None, 0, line), CycleRequest(start, EXPERT, 5.0, 3)]
    both = Planner(cfg, fmap, sc.stop_lines, "cpu", batch=2, extra_stops=1).plan_many(reqs)
    alone = Planner(cfg, fmap, sc.stop_lines, "cpu", extra_stops=1)
    for r, ps in zip(reqs, both, strict=True):
        assert_same_policy_set(ps, alone.plan_many([r])[0])
    assert both[0].n != both[1].n or not np.array_equal(both[0].value, both[1].value)
