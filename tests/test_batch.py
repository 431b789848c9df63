"""Batched planning: one launch sequence plans B independent cycles, each exactly as it is planned alone."""

import dataclasses

import numpy as np
import pytest

from drive_irl.config import configs_dir, load_weights, random_weights
from drive_irl.errors import InputError
from drive_irl.layout import STATE_KEYS
from drive_irl.planner_warp.planner import CycleRequest, Planner, estimate_bytes
from drive_irl.world.generators import make
from drive_irl.world.maps import RoadMap, rasterize
from drive_irl.world.traffic import traffic_inputs

from .conftest import DEVICES, small_config

EXPERT = load_weights(configs_dir() / "weights" / "expert.toml").as_array()


def assert_identical(a, b):
    """Bit for bit: the same policies in the same order, with the same trajectories."""
    assert (a.n, a.selected, a.fallback) == (b.n, b.selected, b.fallback)
    for k in ("features", "value", "distance", "paths", "counts", "valid_candidates", "candidates"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert a.nodes.keys() == b.nodes.keys()
    for k in a.nodes:
        for t, n in enumerate(a.counts):
            np.testing.assert_array_equal(a.nodes[k][t, :n], b.nodes[k][t, :n], err_msg=k)


def requests_of(sc, cfg, times, weights):
    out = []
    for c, (t, w) in enumerate(zip(times, weights, strict=True)):
        d = sc.demonstrations[c % len(sc.demonstrations)]
        s = d.odometry.at(t)
        start = {k: float(s[k][0]) for k in STATE_KEYS}
        traffic = traffic_inputs(sc.vehicles, start, t, cfg, exclude=d.id) if sc.vehicles else None
        out.append(CycleRequest(start, w, t, c, d.odometry, traffic))
    return out


@pytest.mark.parametrize("device", DEVICES)
def test_a_batch_plans_every_cycle_as_it_is_planned_alone(device):
    """Five cycles of the highway (other vehicles, odometry, two weight sets, different times) through a planner of
    batch 3 (a full batch, then one with an unused slot) give the policy sets of a planner of batch 1."""
    sc = make("highway", 2, length_m=600.0)
    cfg = small_config()
    fmap = rasterize(sc)
    rand = random_weights(7).as_array()
    reqs = requests_of(sc, cfg, [3.0, 3.2, 9.0, 14.6, 20.0], [EXPERT, rand, EXPERT, rand, EXPERT])
    assert any(r.traffic is not None and r.traffic.n > 0 for r in reqs)
    one = Planner(cfg, fmap, sc.stop_lines, device)
    alone = [one.plan(r.start, r.weights, r.t0, r.cycle, r.odometry, traffic=r.traffic) for r in reqs]
    batched = Planner(cfg, fmap, sc.stop_lines, device, batch=3).plan_many(reqs)
    assert len(batched) == len(reqs)
    for a, b in zip(alone, batched, strict=True):
        assert a.n > 10
        assert_identical(a, b)
    # learning's copy (no trajectories) is the same too, and an unused slot plans nothing that shows
    light = Planner(cfg, fmap, sc.stop_lines, device, batch=4).plan_many(reqs[:2], trajectories=False)
    for a, b in zip(alone[:2], light, strict=True):
        np.testing.assert_array_equal(a.features, b.features)
        np.testing.assert_array_equal(a.distance, b.distance)


def test_cycles_in_different_map_windows_share_a_batch_and_plan_as_alone(monkeypatch):
    """On a road larger than a window, cycles far apart plan in windows of their own within one launch sequence
    (or, with one window on the device, in two), and each plans as alone, whatever was planned before it."""
    sc = make("curvy", 1, length_m=500.0)
    cfg = small_config(horizon_steps=2)
    od = sc.demonstrations[0].odometry
    reqs = requests_of(sc, cfg, [1.0, float(od.t[-1]) - 3.0, 2.0], [EXPERT] * 3)
    one = Planner(cfg, RoadMap(sc, cfg.features), sc.stop_lines, "cpu")
    alone = [one.plan(r.start, r.weights, r.t0, r.cycle, r.odometry) for r in reqs]
    # the window depends on the start alone: the same policies in the other order
    back = [one.plan(r.start, r.weights, r.t0, r.cycle, r.odometry) for r in reqs[::-1]]
    for a, b in zip(alone, back[::-1], strict=True):
        assert_identical(a, b)
    for windows, n_launches in ((None, 1), (1, 3)):
        pl = Planner(cfg, RoadMap(sc, cfg.features), sc.stop_lines, "cpu", batch=4, windows=windows)
        assert pl.road is not None and pl.W == (4 if windows is None else 1)
        launches: list[list[int]] = []
        run = pl.run_cycle
        monkeypatch.setattr(
            pl, "run_cycle", lambda pl=pl, run=run, seen=launches: (seen.append(pl.slot_window[:]), run())[1]
        )
        batched = pl.plan_many(reqs)
        assert len(launches) == n_launches
        for a, b in zip(alone, batched, strict=True):
            assert_identical(a, b)
    assert launches[0][0] == launches[1][0] == launches[2][0] == 0
    assert len({pl.window_of(float(r.start["x"]), float(r.start["y"])) for r in reqs}) == 2
    with pytest.raises(InputError, match="windows must be 1 to the batch"):
        Planner(cfg, RoadMap(sc, cfg.features), sc.stop_lines, "cpu", batch=2, windows=3)


def test_cycles_on_different_maps_share_a_batch_and_plan_as_alone():
    """Three scenarios as the sites of one planner (maps of different sizes, one with stop lines, one with
    vehicles, one a road planned on windows), their cycles interleaved, batches of 4 over 2 windows (so maps
    leave the device and come back, rasterized again): every cycle plans as on a planner of its own map."""
    cfg = small_config(horizon_steps=2)
    scs = [make("urban", 1, length_m=200.0), make("highway", 2, length_m=300.0), make("curvy", 1, length_m=500.0)]
    maps = [RoadMap(scs[0], cfg.features), rasterize(scs[1]), RoadMap(scs[2], cfg.features)]
    per = [requests_of(sc, cfg, [1.0, 2.6], [EXPERT, random_weights(7).as_array()]) for sc in scs]
    alone = [
        [
            Planner(cfg, m, sc.stop_lines, "cpu").plan(r.start, r.weights, r.t0, r.cycle, r.odometry, traffic=r.traffic)
            for r in rs
        ]
        for m, sc, rs in zip(maps, scs, per, strict=True)
    ]
    maps[0].forget_dense()
    rasterized = [0]
    dense = maps[0].dense
    maps[0].dense = lambda: (rasterized.__setitem__(0, rasterized[0] + int(maps[0]._dense is None)), dense())[1]
    pl = Planner(cfg, [(m, sc.stop_lines) for m, sc in zip(maps, scs, strict=True)], device="cpu", batch=4, windows=2)
    assert pl.road is None and pl.sites[2].road is not None and pl.W == 2
    reqs = []
    for c in range(2):
        for i, rs in enumerate(per):
            reqs.append(CycleRequest(**{**vars(rs[c]), "site": i}))
    got = pl.plan_many(reqs)
    for k, (c, i) in enumerate((c, i) for c in range(2) for i in range(3)):
        assert_identical(alone[i][c], got[k])
    assert rasterized[0] >= 2  # the whole map left the device, was let go and came back
    with pytest.raises(ValueError, match="site 3 of a planner of 3"):
        pl.plan_many([CycleRequest(**{**vars(reqs[0]), "site": 3})])


def test_a_host_that_cannot_lock_a_batchs_policy_sets_gets_a_clear_error(monkeypatch):
    """The page-locked memory a launch sequence's policy sets are copied into (CUDA) is refused in one line."""
    from drive_irl.errors import ResourceError
    from drive_irl.planner_warp import planner as pl

    sc = make("straight", 1, length_m=200.0)
    p = Planner(small_config(horizon_steps=2), rasterize(sc), sc.stop_lines, "cpu", batch=3)

    def refuse(*a, **k):
        raise RuntimeError("Failed to allocate")

    monkeypatch.setattr(pl.wp, "empty", refuse)
    with pytest.raises(ResourceError, match="cannot lock .* MiB of host memory .* batch of 3 cycles; lower --batch"):
        p._new_stage()


def test_batch_size_is_checked_and_memory_grows_with_it():
    sc = make("straight", 0, length_m=100.0)
    fmap = rasterize(sc)
    cfg = small_config()
    with pytest.raises(InputError, match="batch must be 1 to 1024"):
        Planner(cfg, fmap, (), "cpu", batch=0)
    assert Planner(cfg, fmap, (), "cpu", batch=None).B == 1  # the CPU plans one cycle at a time
    cells = fmap.data.shape[0] * fmap.data.shape[1]
    one, four = estimate_bytes(cfg, cells, 1), estimate_bytes(cfg, cells, 4)
    assert four - one == 3 * (estimate_bytes(cfg, 0, 2) - estimate_bytes(cfg, 0, 1))


def test_planners_that_share_a_gpu_size_their_batches_for_their_share_of_its_memory():
    from types import SimpleNamespace

    from drive_irl.planner_warp.planner import auto_batch, memory_share

    cfg, cells = small_config(), 1024
    gpu = SimpleNamespace(is_cuda=True, free_memory=2 * estimate_bytes(cfg, cells, 64))
    quarter = SimpleNamespace(is_cuda=True, free_memory=gpu.free_memory / 4)
    assert auto_batch(cfg, cells, gpu) == 64  # half the free memory
    alone_on_a_quarter = auto_batch(cfg, cells, quarter)
    with memory_share(0.25):
        assert auto_batch(cfg, cells, gpu) == alone_on_a_quarter == 8
    assert auto_batch(cfg, cells, gpu) == 64, "the share holds only within its block"
    with pytest.raises(ValueError, match="memory share"):
        with memory_share(0.0):
            pass


def test_record_and_evaluate_give_the_same_results_for_any_batch(tmp_path):
    """Two scenarios (one with other vehicles), several demonstrations of different lengths: the buffers and the
    evaluation of a batched run equal those of the one-cycle-at-a-time run."""
    from drive_irl.irl.buffer import read_buffer
    from drive_irl.irl.evaluate import evaluate
    from drive_irl.irl.record import record

    cfg = small_config()
    jobs = [(make("highway", 2, length_m=600.0), None), (make("curvy", 3, length_m=300.0), None)]
    expert = load_weights(configs_dir() / "weights" / "expert.toml")
    for b in (1, 4):
        st = record(jobs, cfg, expert, str(tmp_path / f"b{b}.h5"), stride=4, max_cycles=6, batch=b)
        assert st.cycles > 6
    one, four = (read_buffer(tmp_path / f"b{b}.h5") for b in (1, 4))
    assert one.n_cycles == st.cycles and one.sources == four.sources
    keys = ("features", "distance", "value", "offset", "count", "demo_offset", "demo_count", "demo_index")
    for k in (*keys, "selected", "start_state", "t", "source", "best_distance", "fallback"):
        np.testing.assert_array_equal(getattr(one, k), getattr(four, k), err_msg=k)
    ws = {"expert": expert, "random_7": random_weights(7)}
    a = evaluate(jobs, cfg, ws, expert, stride=4, max_cycles=6, batch=1)
    b = evaluate(jobs, cfg, ws, expert, stride=4, max_cycles=6, batch=3)
    assert a.keys() == b.keys()
    for name in a:
        for k in a[name]:
            np.testing.assert_array_equal(a[name][k], b[name][k], err_msg=f"{name} {k}")
    # read with every policy's trajectory (for the figures of the cycles) instead of the selected actions alone
    from drive_irl.planner_warp.frames import FrameLog

    log = FrameLog(tmp_path / "frames.h5", "evaluate", cfg.planner.horizon_steps)
    with_frames = evaluate(jobs, cfg, ws, expert, stride=4, max_cycles=6, batch=3, frames=log)
    log.close()
    for name in a:
        for k in a[name]:
            np.testing.assert_array_equal(with_frames[name][k], b[name][k], err_msg=f"frames {name} {k}")
    # the reward functions share each cycle's inputs: each evaluated alone gives its own columns unchanged
    alone = evaluate(jobs, cfg, {"random_7": ws["random_7"]}, expert, stride=4, max_cycles=6, batch=3)
    for k in alone["random_7"]:
        np.testing.assert_array_equal(alone["random_7"][k], a["random_7"][k], err_msg=f"alone {k}")


def test_evaluate_prepares_each_cycles_vehicle_inputs_once_for_all_reward_functions(monkeypatch):
    from drive_irl.irl import record as rec
    from drive_irl.irl.evaluate import evaluate

    calls = []
    real = rec.traffic_inputs
    monkeypatch.setattr(rec, "traffic_inputs", lambda *a, **k: calls.append(a[2]) or real(*a, **k))
    sc = make("highway", 2, length_m=400.0)
    ws = {
        "expert": load_weights(configs_dir() / "weights" / "expert.toml"),
        "random_7": random_weights(7),
        "random_8": random_weights(8),
    }
    res = evaluate([(sc, None)], small_config(), ws, None, stride=4, max_cycles=3)
    n = len(res["expert"]["t"]) + int(res["expert"]["left_out"])
    assert n >= 3 and len(calls) == n, "one preparation per cycle, not one per cycle and reward function"


@pytest.mark.parametrize("device", DEVICES)
def test_playback_with_sequences_queued_ahead_plans_every_cycle_as_alone(device):
    """Seven cycles of the highway in batches of 2: on CUDA the next launch sequence is queued before the one
    before is read (its results copied behind it); every policy set is the one its cycle gives alone, also after
    a caller that stopped half-way, and with trajectories (read before the next launch)."""
    from drive_irl.irl.record import Playback

    sc = make("highway", 2, length_m=600.0)
    cfg = small_config()
    d = sc.demonstrations[0]
    items = [(d, 3.0 + 1.7 * c, c) for c in range(7)]
    pb = Playback(sc, cfg, device, batch=2)
    one = Planner(cfg, rasterize(sc), sc.stop_lines, device)

    def alone(c):
        r, _ = pb.request(d, items[c][1], c, EXPERT)
        return one.plan(r.start, r.weights, r.t0, r.cycle, r.odometry, traffic=r.traffic, stops=r.stops)

    gen = pb.cycles(items[:5], EXPERT)  # a caller that stops after two of five cycles
    next(gen), next(gen)
    assert len(pb.planner._staged) == (2 if pb.planner.device.is_cuda else 0)  # the next two sequences unread
    gen.close()
    assert not pb.planner._staged
    for c, r in enumerate(pb.cycles(items, EXPERT)):
        a = alone(c)
        assert a.n > 10
        np.testing.assert_array_equal(r.ps.features, a.features)
        np.testing.assert_array_equal(r.ps.distance, a.distance)
        np.testing.assert_array_equal(r.ps.counts, a.counts)
        np.testing.assert_array_equal(r.ps.valid_candidates, a.valid_candidates)
    assert not pb.planner._staged
    for c, r in enumerate(pb.cycles(items[:3], EXPERT, trajectories=True)):
        assert_identical(r.ps, alone(c))
    # what executing the selected policy needs (evaluate): its actions alone, as read with every trajectory
    for c, r in enumerate(pb.cycles(items, EXPERT, selected=True)):
        a = alone(c)
        assert r.ps.selected == a.selected >= 0 and not r.ps.nodes
        assert r.ps.actions(r.ps.selected) == a.actions(a.selected)
        np.testing.assert_array_equal(r.ps.features, a.features)
        with pytest.raises(ValueError, match="not read"):
            r.ps.actions(r.ps.selected + 1)


@pytest.mark.parametrize("device", DEVICES)
def test_batched_playback_hands_out_every_cycle_before_a_bad_one(device):
    """An input error while the next batch is prepared comes after the cycles before it, as one at a time."""
    from drive_irl.irl.record import Playback

    sc = make("straight", 1, length_m=200.0)
    d = sc.demonstrations[0]
    pb = Playback(sc, small_config(horizon_steps=2), device, batch=2)
    items = [(d, 1.0, 0), (d, 1.2, 1), (d, 1.4, 2), (d, float(d.odometry.t[-1]) + 50.0, 3), (d, 1.6, 4)]
    got = []
    with pytest.raises(InputError, match="outside the record"):
        for r in pb.cycles(items, EXPERT):
            got.append(r.ps.n)
    assert len(got) == 3 and min(got) > 0


def test_recordings_that_share_an_input_cache_prepare_each_cycle_once_and_write_the_same_buffers(tmp_path, monkeypatch):
    from drive_irl.irl import record as rec
    from drive_irl.irl.buffer import read_buffer

    calls = []
    real = rec.traffic_inputs
    monkeypatch.setattr(rec, "traffic_inputs", lambda *a, **k: calls.append(a[2]) or real(*a, **k))
    jobs = [(make("highway", 2, length_m=400.0), None)]
    cfg, expert = small_config(), load_weights(configs_dir() / "weights" / "expert.toml")
    st = rec.record(jobs, cfg, expert, str(tmp_path / "alone.h5"), stride=4, max_cycles=3)
    inputs = rec.InputCache()
    for i, w in enumerate((expert, random_weights(7), expert)):
        rec.record(jobs, cfg, w, str(tmp_path / f"shared{i}.h5"), stride=4, max_cycles=3, inputs=inputs)
    assert len(calls) == 2 * st.cycles, "the shared recordings prepared each cycle once"
    # the cycles, then the map and the vehicles' head stops (world/signals.py) of each later recording
    assert inputs.hits == 2 * st.cycles + 4 and 0 < inputs.bytes <= inputs.max_bytes
    kept = inputs.road_map(jobs[0][0], cfg.features)
    assert kept.kept and kept._dense is not None, "the map is rasterized once for the three recordings"
    alone, again = read_buffer(tmp_path / "alone.h5"), read_buffer(tmp_path / "shared2.h5")
    for k in ("features", "distance", "value", "demo_index", "selected", "start_state", "t", "best_distance"):
        np.testing.assert_array_equal(getattr(alone, k), getattr(again, k), err_msg=k)
    # another configuration (a wider traffic margin) is another cycle: prepared anew, not taken from the cache
    wider = dataclasses.replace(cfg, traffic=dataclasses.replace(cfg.traffic, margin_m=0.5))
    rec.record(jobs, wider, expert, str(tmp_path / "wider.h5"), stride=4, max_cycles=3, inputs=inputs)
    assert len(calls) == 3 * st.cycles
    # bounded: least recently used entries leave first, the newest stays
    small = rec.InputCache(max_bytes=3 * rec.InputCache.ENTRY_BYTES)
    d = jobs[0][0].demonstrations[0]
    for t in range(5):
        small.put(("k", t), d, (), ({}, None, [], None))
    assert small.bytes <= small.max_bytes and len(small._entries) == 3
    assert small.get(("k", 4), d, ()) is not None and small.get(("k", 0), d, ()) is None
    assert small.get(("k", 4), jobs[0][0].demonstrations[0], ("other vehicles",)) is None


def test_a_buffer_kept_in_memory_equals_the_file_read_back(tmp_path):
    """record(into=...) (what re-recording uses) gives what read_buffer gives of the file: every array with its
    dtype, the attributes and the sources; empty too."""
    from drive_irl.irl.buffer import BufferWriter, read_buffer
    from drive_irl.irl.record import record

    jobs = [(make("highway", 2, length_m=400.0), None), (make("curvy", 3, length_m=250.0), None)]
    got: list = []
    record(jobs, small_config(), random_weights(7), str(tmp_path / "b.h5"), stride=4, max_cycles=3, into=got)
    back = read_buffer(tmp_path / "b.h5")
    kept = got[0]
    assert kept.n_cycles == back.n_cycles > 3 and kept.sources == back.sources and kept.attrs == back.attrs
    for k in ("features", "distance", "value", "offset", "count", "demo_offset", "demo_count", "demo_index"):
        a, b = getattr(kept, k), getattr(back, k)
        assert a.dtype == b.dtype and np.array_equal(a, b), k
    for k in ("selected", "start_state", "t", "source", "best_distance", "fallback"):
        a, b = getattr(kept, k), getattr(back, k)
        assert a.dtype == b.dtype and np.array_equal(a, b), k
    with BufferWriter(tmp_path / "e.h5", {"config": "{}"}, keep=True) as w:
        pass
    empty, empty_back = w.buffer(), read_buffer(tmp_path / "e.h5")
    assert empty.n_cycles == empty_back.n_cycles == 0 and empty.features.shape == empty_back.features.shape
    with pytest.raises(ValueError, match="resumed"):
        BufferWriter(tmp_path / "b.h5", {}, resume=True, keep=True)


def test_cpu_planners_in_threads_plan_every_cycle_as_one_planner_does():
    """Playback on the CPU with three planners in threads (cycles handed to whichever is free): the same
    policy sets, in the same order, as one planner, among the vehicles of the synthetic highway."""
    from drive_irl.irl.record import Playback, cycle_times

    sc = make("highway", 2, length_m=400.0)
    cfg = small_config()
    items = [(d, float(t), c) for d in sc.demonstrations for c, t in enumerate(cycle_times(d, cfg)[::4][:6])]
    one = list(Playback(sc, cfg, "cpu", threads=1).cycles(items, EXPERT))
    pb = Playback(sc, cfg, "cpu", threads=3)
    assert len(pb.helpers) == 2
    many = list(pb.cycles(items, EXPERT))
    assert len(one) == len(many) == len(items) > 3
    assert any(r.traffic is not None for r in one), "the cycles should have vehicles"
    for a, b in zip(one, many, strict=True):
        for k in ("features", "value", "distance", "counts", "valid_candidates"):
            np.testing.assert_array_equal(getattr(a.ps, k), getattr(b.ps, k))
        assert a.ps.selected == b.ps.selected and a.start == b.start
