"""Situational rewards: the context entries against hand-computed cases, the model's gradient against finite
differences, zero modulation equal to the linear reward, the model file, buffers with contexts, determinism."""

import dataclasses
import json
import math

import h5py
import numpy as np
import pytest

from drive_irl.config import ConfigError, Weights, configs_dir, load_weights, random_weights
from drive_irl.errors import InputError
from drive_irl.irl.maxent import Batch, cycle_stats, padded_blocks
from drive_irl.irl.situational import SituationalConfig, context_cycles, fit_situational, likelihood_gradient
from drive_irl.layout import CONTEXT_INDEX, CONTEXT_NAMES, CONTEXT_REACH_M, K, X, context_table
from drive_irl.rewards.situational import SituationalModel, load_reward, new_model, write_model
from drive_irl.world.context import ContextBuilder
from drive_irl.world.generators import make
from drive_irl.world.odometry import Odometry
from drive_irl.world.scenario import StopLine, Vehicle

from .conftest import CUDA_DEVICES, ROOT, run_cli, small_config


def synthetic_batch(rng, cycles=6, most=9):
    counts = rng.integers(3, most + 1, cycles)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    f = rng.uniform(0, 2, (int(counts.sum()), K))
    d = rng.uniform(0, 3, int(counts.sum()))
    demo_rows = np.array([s + rng.integers(0, c) for s, c in zip(starts, counts, strict=True)])
    return Batch(f, d, starts, demo_rows, np.arange(cycles))


def base_weights(seed=3):
    theta = np.asarray(random_weights(seed, "traffic").theta) + 0.1
    return Weights.from_array(theta, np.full(K, 1.0), feature_set="traffic")


@pytest.mark.parametrize("padded", [False, True])
def test_the_likelihood_gradient_through_the_network_matches_finite_differences(rng, padded):
    b = synthetic_batch(rng)
    if padded:
        b.padded, b.padded_distance = padded_blocks(b.features, b.distance, b.starts)
    ctx = rng.normal(0, 1, (b.n_cycles, X))
    m = new_model(base_weights(), ctx, seed=1)
    flat = m.params() + rng.normal(0, 0.3, m.params().shape)  # away from zero, every layer active
    beyond = ctx.copy()
    beyond[::2] *= 1.4  # some contexts beyond the training box: clipped and faded
    xs, ones = m.inputs(beyond), np.ones(K)
    assert 0.0 < xs[1].min() < 1.0 and xs[1].max() == 1.0
    _, g, _ = likelihood_gradient(m, flat, xs, b, ones)
    eps, num = 1e-6, np.zeros_like(flat)
    for i in range(len(flat)):
        e = np.zeros_like(flat)
        e[i] = eps
        up = likelihood_gradient(m, flat + e, xs, b, ones)[0]
        num[i] = (up - likelihood_gradient(m, flat - e, xs, b, ones)[0]) / (2 * eps)
    np.testing.assert_allclose(g, num, atol=1e-7, rtol=1e-5)
    assert np.abs(g).max() > 1e-3


def test_zero_modulation_gives_the_linear_weights_exactly(rng):
    base = base_weights()
    ctx = rng.normal(5, 3, (40, X)).astype(np.float32)
    m = new_model(base, ctx, seed=4)
    th = m.thetas(ctx)
    assert th.dtype == np.float32 and np.array_equal(th, np.tile(base.as_array(), (40, 1)))
    b = synthetic_batch(rng)
    one = cycle_stats(np.asarray(base.theta), b)
    many = cycle_stats(np.tile(np.asarray(base.theta), (b.n_cycles, 1)), b)
    for k in one:
        np.testing.assert_allclose(many[k], one[k], rtol=1e-12, atol=1e-12)


def test_a_context_far_outside_the_training_contexts_falls_back_to_the_linear_weights(rng):
    base = base_weights()
    ctx = rng.normal(5, 1, (50, X))
    m = new_model(base, ctx, seed=4)
    m = m.with_params(m.params() + rng.normal(0, 0.5, m.params().shape))
    far = ctx[:3].copy()
    far[:, CONTEXT_INDEX["speed"]] = 5 + 60.0  # sixty standard deviations away: another kind of road
    assert np.array_equal(m.thetas(far), np.tile(base.as_array(), (3, 1)))
    inside = m.thetas(ctx[:3])
    assert not np.allclose(inside, np.tile(base.as_array(), (3, 1)))
    near = ctx[:1].copy()  # half a standard deviation beyond the largest speed seen: most of the modulation stays
    near[0, CONTEXT_INDEX["speed"]] = ctx[:, CONTEXT_INDEX["speed"]].max() + 0.5 * m.std[CONTEXT_INDEX["speed"]]
    assert m.guard(near)[0] == pytest.approx(np.exp(-0.125))


def test_a_model_file_round_trips_and_bad_ones_name_the_file_and_key(tmp_path, rng):
    lin = load_weights(configs_dir() / "weights" / "expert.toml")
    lin = dataclasses.replace(lin, scales=tuple(np.linspace(0.5, 2.0, K).tolist()))
    m = new_model(lin, rng.normal(0, 2, (30, X)), seed=2)
    m = m.with_params(m.params() + rng.normal(0, 0.2, m.params().shape))
    p = tmp_path / "model.toml"
    write_model(m, p)
    back = load_reward(p)
    assert isinstance(back, SituationalModel)
    assert np.array_equal(back.params(), m.params()) and np.array_equal(back.mean, m.mean)
    assert np.array_equal(back.lo, m.lo) and np.array_equal(back.hi, m.hi) and back.reach == m.reach
    ctx = rng.normal(0, 2, (5, X))
    assert np.array_equal(back.thetas(ctx), m.thetas(ctx))
    assert isinstance(load_reward(configs_dir() / "weights" / "expert.toml"), Weights)
    text = p.read_text()
    bad = {
        "nan.toml": (text.replace("b1 = [", "b1 = [nan, ", 1), "[network] b1"),
        "ctx.toml": (text.replace("speed = [", "sped = [", 1), "[contexts]"),
        "std.toml": (text.replace(f"{float(m.std[0])!r},", "-1.0,", 1), "[contexts] speed"),
        "box.toml": (
            text.replace(f"{float(m.lo[0])!r}, {float(m.hi[0])!r}]", f"{float(m.hi[0]) + 1}, 0.0]", 1),
            "[contexts] speed",
        ),  # fmt: skip
        "reach.toml": (text.replace("reach = 1.0", "reach = 0.0"), "[model] reach"),
        "version.toml": (text.replace("version = 1", "version = 9"), "[model] version"),
        "hidden.toml": (text.replace("hidden = 32", "hidden = 3"), "[network] w1"),
        "huge.toml": (text.replace("b2 = [", "b2 = [1e9, ", 1), "[network] b2"),
        "nonorm.toml": (text[: text.index("[normalization]")] + text[text.index("[contexts]") :], "[normalization]"),
    }
    for name, (body, key) in bad.items():
        f = tmp_path / name
        f.write_text(body)
        with pytest.raises(ConfigError) as e:
            load_reward(f)
        msg = str(e.value)
        assert str(f) in msg and key in msg and "\n" not in msg, (name, msg)
    with pytest.raises(ConfigError, match="situational reward model"):
        load_weights(p)


def test_the_cli_refuses_a_bad_model_file_in_one_line(tmp_path, capsys):
    f = tmp_path / "m.toml"
    f.write_text('[model]\nformat = "drive-irl-situational-model"\nversion = 1\nhidden = 4\n')
    code, _, err = run_cli(["plan", "--scenario", "x.json", "--weights", f, "--out", tmp_path / "o"], capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1 and str(f) in err, err


def straight_with(vehicles=(), stop_lines=()):
    sc = make("straight", 1, length_m=400.0)
    return dataclasses.replace(sc, vehicles=tuple(vehicles), stop_lines=tuple(stop_lines))


def follower(vid, demo, ahead, lateral, v, t):
    """A car driving the demonstration's heading ``ahead`` and ``lateral`` [m] of its pose at times t, speed v."""
    o = demo.odometry.at(t)
    c, s = np.cos(o["yaw"]), np.sin(o["yaw"])
    cols = {"t": t, "x": o["x"] + c * ahead - s * lateral, "y": o["y"] + s * ahead + c * lateral,
            "yaw": o["yaw"], "v": v}  # fmt: skip
    return Vehicle(vid, 4.0, 1.8, Odometry.from_columns(cols, vid))


def test_context_entries_against_hand_computed_cases():
    cfg = small_config()
    sc = make("straight", 1, length_m=400.0)
    demo = sc.demonstrations[0]
    t = np.arange(float(demo.odometry.t[0]), float(demo.odometry.t[0]) + 12.0, 0.5)
    v_lead = np.linspace(10.0, 14.0, len(t))  # the car ahead speeds up: +0.2 m/s in 1 s (0.5 s steps)
    lead = follower("lead", demo, 25.0, 0.0, v_lead, t)
    side = follower("side", demo, 9.0, 3.5, np.full(len(t), 12.0), t)
    far = follower("far", demo, 150.0, 0.0, np.full(len(t), 12.0), t)
    o = demo.odometry.at(8.0)
    c, s = math.cos(o["yaw"][0]), math.sin(o["yaw"][0])
    line = np.array([[o["x"][0] + 40 * c + 3 * s, o["y"][0] + 40 * s - 3 * c],
                     [o["x"][0] + 40 * c - 3 * s, o["y"][0] + 40 * s + 3 * c]])  # fmt: skip
    stop = StopLine("s", line, ((7.0, 9.0),), float(o["yaw"][0]))
    b = ContextBuilder(straight_with([lead, side, far], [stop]), cfg)
    x = b.contexts(demo.odometry, [8.0], demo.id)[0]
    v = float(o["v"][0])
    got = dict(zip(CONTEXT_NAMES, x.tolist(), strict=True))
    assert got["speed"] == pytest.approx(v, abs=1e-5)
    assert got["speed_trend"] == pytest.approx(v - float(demo.odometry.at(6.0)["v"][0]), abs=1e-4)
    half_lengths = 0.5 * cfg.vehicle.length_m + 0.5 * 4.0
    assert got["lead_gap"] == pytest.approx(25.0 - half_lengths, abs=1e-3)
    vl = float(np.interp(8.0, t, v_lead))
    assert got["lead_closing"] == pytest.approx(v - vl, abs=1e-4)
    assert got["lead_trend"] == pytest.approx(vl - float(np.interp(7.0, t, v_lead)), abs=1e-4)
    assert got["beside_gap"] == pytest.approx(9.0 - half_lengths, abs=1e-3)
    assert got["stop_distance"] == pytest.approx(40.0, abs=1e-3)
    assert got["speed_limit"] == pytest.approx(22.0, abs=0.05) and got["curve_ahead"] == pytest.approx(0.0, abs=1e-3)
    # green at t = 10 (its red window is 7 to 9 s), and no cars: the entries read their "none" values
    empty = ContextBuilder(straight_with((), [stop]), cfg).contexts(demo.odometry, [10.0], demo.id)[0]
    assert empty[CONTEXT_INDEX["stop_distance"]] == CONTEXT_REACH_M
    assert empty[CONTEXT_INDEX["lead_gap"]] == CONTEXT_REACH_M and empty[CONTEXT_INDEX["lead_closing"]] == 0.0
    # nothing of the future: a drive cut at t gives the context at t of the whole drive
    cut = {k: getattr(demo.odometry, k)[demo.odometry.t <= 8.0 + 1e-9] for k in ("t", "x", "y", "yaw", "v", "a")}
    assert np.array_equal(b.context(cut, 8.0, demo.id), b.context(vars(demo.odometry), 8.0, demo.id))


def test_context_table_is_current_in_the_docs():
    assert context_table() in (ROOT / "docs" / "features.md").read_text()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A tiny recording with contexts (two drivers on a curvy road, the small planner)."""
    from drive_irl.irl.buffer import read_buffer
    from drive_irl.irl.record import record

    d = tmp_path_factory.mktemp("sit")
    cfg = small_config()
    sc = make("curvy", 2, length_m=250.0)
    second = dataclasses.replace(sc.demonstrations[0], id="b")
    sc = dataclasses.replace(sc, demonstrations=(*sc.demonstrations, second))
    expert = load_weights(configs_dir() / "weights" / "expert.toml")
    record([(sc, None)], cfg, expert, str(d / "b.h5"), "cpu", stride=4, max_cycles=12)
    return d, sc, cfg, read_buffer(d / "b.h5")


def test_a_buffer_stores_each_cycles_context_as_the_builder_computes_it(recorded):
    d, sc, cfg, buf = recorded
    assert buf.context.shape == (buf.n_cycles, X) and np.isfinite(buf.context).all()
    b = ContextBuilder(sc, cfg)
    for c in (0, buf.n_cycles - 1):
        src = buf.sources[int(buf.source[c])]
        demo = sc.demo(src["demo"])
        np.testing.assert_array_equal(buf.context[c], b.contexts(demo.odometry, [float(buf.t[c])], demo.id)[0])
    with h5py.File(d / "b.h5") as f:
        assert json.loads(f.attrs["context_names"]) == list(CONTEXT_NAMES) and f.attrs["schema_version"] >= 5


def test_a_buffer_without_contexts_is_refused_for_a_situational_model_in_one_line(recorded, tmp_path):
    import shutil

    from drive_irl.irl.buffer import read_buffer

    d, *_ = recorded
    old = tmp_path / "v4.h5"
    shutil.copy(d / "b.h5", old)
    with h5py.File(old, "a") as f:  # a buffer as version 4 wrote it
        f.attrs["schema_version"] = 4
        del f["cycles/context"]
        del f.attrs["context_names"]
    b = read_buffer(old)
    assert np.isnan(b.context).all()
    with pytest.raises(InputError, match="without contexts") as e:
        context_cycles([b])
    assert str(old) in str(e.value) and "\n" not in str(e.value)


def test_a_situational_model_is_reproducible_from_its_seed_and_starts_at_the_linear_reward(recorded):
    _, _, _, buf = recorded
    from drive_irl.irl.train import collect_cycles, feature_scales

    lin = load_weights(configs_dir() / "weights" / "expert.toml")
    lin = dataclasses.replace(lin, scales=tuple(feature_scales(collect_cycles([buf])).tolist()))
    cfg = SituationalConfig(epochs=4, batch_cycles=4, seed=3)
    a = fit_situational([buf], lin, cfg=cfg, val_fraction=0.5)
    b = fit_situational([buf], lin, cfg=cfg, val_fraction=0.5)
    assert np.array_equal(a.model.params(), b.model.params()) and a.history == b.history
    assert a.history[0]["mean_abs_h"] == 0.0 and len(a.history) == 5
    low = min(h["val_od"] for h in a.history)
    v0 = a.history[0]["val_od"]  # the lowest epoch, if 1 % below the linear reward's; else the linear reward
    assert a.history[a.chosen_epoch]["val_od"] == (low if low < 0.99 * v0 else v0)
    c = fit_situational([buf], lin, cfg=dataclasses.replace(cfg, seed=4), val_fraction=0.5)
    assert not np.array_equal(a.model.params(), c.model.params())


def test_zero_modulation_plans_and_scores_as_the_linear_reward_to_the_last_digit(recorded):
    """evaluate (playback) and a closed-loop drive with a model whose last layer is zero: every figure equal to
    the linear weights' it starts from."""
    from drive_irl.irl.evaluate import evaluate
    from drive_irl.planner_warp.mpc import drive_closed_loop
    from drive_irl.planner_warp.planner import Planner
    from drive_irl.rewards.situational import closed_loop_weights
    from drive_irl.world.maps import RoadMap

    _, sc, cfg, buf = recorded
    lin = dataclasses.replace(load_weights(configs_dir() / "weights" / "expert.toml"), scales=tuple([1.0] * K))
    zero = new_model(lin, buf.context, seed=5)
    res = evaluate([(sc, None)], cfg, {"lin": lin, "zero": zero}, lin, "cpu", stride=6, max_cycles=4)
    for k, v in res["lin"].items():
        a, b = np.asarray(v), np.asarray(res["zero"][k])
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), k
    fmap = RoadMap(sc, cfg.features)
    rows = []
    for w in (lin, zero):
        theta = closed_loop_weights(w, ContextBuilder(sc, cfg, fmap), sc.demonstrations[0].id)
        rows.append(drive_closed_loop(sc, fmap, cfg, theta, Planner(cfg, fmap, sc.stop_lines, "cpu"), cycles=6).rows)
    assert callable(closed_loop_weights(zero, None, None)) and np.array_equal(np.array(rows[0]), np.array(rows[1]))


@pytest.mark.cuda
@pytest.mark.skipif(not CUDA_DEVICES, reason="no CUDA device")
def test_a_situational_model_plans_the_same_on_cpu_and_cuda(recorded):
    """record under a model with non-zero modulation on both devices: the same contexts and weights per cycle,
    the same policy sets within the planner's CPU / CUDA tolerance (docs/reliability.md)."""
    from drive_irl.irl.buffer import read_buffer
    from drive_irl.irl.record import record

    d, sc, cfg, buf = recorded
    lin = dataclasses.replace(load_weights(configs_dir() / "weights" / "expert.toml"), scales=tuple([1.0] * K))
    m = new_model(lin, buf.context, seed=6)
    m = m.with_params(m.params() + np.random.default_rng(6).normal(0.0, 0.5, m.params().shape))
    got = {}
    for dev in ("cpu", CUDA_DEVICES[0]):
        record([(sc, None)], cfg, m, str(d / f"m_{dev}.h5"), dev, stride=4, max_cycles=12, overwrite=True)
        got[dev] = read_buffer(d / f"m_{dev}.h5")
    a, b = got["cpu"], got[CUDA_DEVICES[0]]
    assert np.array_equal(a.context, b.context) and np.array_equal(a.count > 0, b.count > 0)
    assert np.all(np.abs(a.best_distance - b.best_distance) <= 2e-2 * np.maximum(np.abs(a.best_distance), 1.0))


def test_evaluate_keeps_each_cycles_weights_and_render_draws_them(recorded, tmp_path, capsys):
    """evaluate --frames of a situational model: frames.h5 holds the weights each cycle planned with (the model's
    own for that cycle's context); render draws the frame with the model's weights beside the scene; report.html
    carries the weights over the drive."""
    from drive_irl.planner_warp.frames import read_frames
    from drive_irl.world.scenario import read_scenario, write_scenario

    _, sc, cfg, buf = recorded
    lin = dataclasses.replace(load_weights(configs_dir() / "weights" / "expert.toml"), scales=tuple([1.0] * K))
    m = new_model(lin, buf.context, seed=8)
    m = m.with_params(m.params() + np.random.default_rng(8).normal(0.0, 0.5, m.params().shape))
    write_model(m, tmp_path / "model.toml")
    write_scenario(sc, tmp_path / "s.json")
    (tmp_path / "p.toml").write_text(
        "[planner]\nbudget = 64\nactions_lon = 4\nactions_lat = 4\nhorizon_steps = 4\nsubsteps = 5\n"
    )
    args = ["evaluate", "--scenario", tmp_path / "s.json", "--weights", f"sit={tmp_path / 'model.toml'}",
            "--weights", "expert", "--frames", "sit", "--config", tmp_path / "p.toml", "--max-cycles", "4",
            "--stride", "4", "--out", tmp_path / "ev"]  # fmt: skip
    code, _, err = run_cli(args, capsys)
    assert code == 0, err
    fr = read_frames(tmp_path / "ev" / "frames.h5")
    sc = read_scenario(tmp_path / "s.json")  # as the command read it (coordinates rounded in the file)
    demo = sc.demo(fr.demonstration[0])
    want = m.thetas(ContextBuilder(sc, cfg).contexts(demo.odometry, fr.t[fr.demonstration == demo.id], demo.id))
    np.testing.assert_array_equal(fr.theta[fr.demonstration == demo.id], want)
    assert (tmp_path / "ev" / "weights_over_drive_sit.png").is_file()
    assert "weights_over_drive_sit" in (tmp_path / "ev" / "report.md").read_text()
    code, _, err = run_cli(["render", tmp_path / "ev", "--out", tmp_path / "f.png", "--cycle", "1",
                            "--config", tmp_path / "p.toml"], capsys)  # fmt: skip
    assert code == 0 and (tmp_path / "f.png").is_file(), err
