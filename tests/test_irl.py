"""IRL numerics, replay buffers and recording."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drive_irl.config import TrainConfig, configs_dir, load_weights, random_weights
from drive_irl.errors import InputError
from drive_irl.irl.buffer import BufferWriter, CycleRecord, read_buffer
from drive_irl.irl.evaluate import BASELINES
from drive_irl.irl.maxent import Batch, cycle_stats, gradient, log_likelihood, segment_softmax
from drive_irl.irl.record import record, rerecorder
from drive_irl.irl.train import split_by_car, train
from drive_irl.layout import K
from drive_irl.world.generators import make

from .conftest import ROOT, small_config


def random_batch(rng, sizes=(30, 17, 50), demos=2):
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    feats = rng.gamma(2.0, 1.0, (sum(sizes), K))
    rows, cyc = [], []
    for c, (s, n) in enumerate(zip(starts, sizes, strict=True)):
        for r in rng.choice(n, demos, replace=False):
            rows.append(s + r)
            cyc.append(c)
    return Batch(feats, rng.uniform(0, 2, sum(sizes)), starts, np.array(rows), np.array(cyc))


def test_gradient_matches_finite_differences(rng):
    b = random_batch(rng)
    theta = rng.uniform(0.1, 1.0, K)
    g, _ = gradient(theta, b)
    eps = 1e-6
    num = np.array(
        [(log_likelihood(theta + eps * e, b) - log_likelihood(theta - eps * e, b)) / (2 * eps) for e in np.eye(K)]
    )
    np.testing.assert_allclose(g, num, rtol=1e-5, atol=1e-7)


def test_equal_sized_fast_path_matches_general_path(rng):
    b = random_batch(rng, sizes=(40, 40, 40))
    theta = rng.uniform(0, 1, K)
    fast = cycle_stats(theta, b)
    b2 = Batch(b.features, b.distance, b.starts, b.demo_rows, b.demo_cycle)
    b2.starts = b.starts.copy()
    general = cycle_stats(
        theta,
        Batch(
            np.concatenate([b.features, b.features[:1]]),
            np.concatenate([b.distance, b.distance[:1]]),
            np.append(b.starts, 120),
            np.append(b.demo_rows, 120),
            np.append(b.demo_cycle, 3),
        ),
    )
    for k in ("e_f", "ll", "evd", "ed"):
        np.testing.assert_allclose(fast[k], general[k][:3], rtol=1e-9)


def test_softmax_is_a_distribution_and_stable_for_huge_weights(rng):
    b = random_batch(rng)
    for scale in (1.0, 1e3, 1e8):
        st_ = cycle_stats(rng.uniform(0, 1, K) * scale, b)
        assert np.all(np.isfinite(st_["e_f"])) and np.all(np.isfinite(st_["ll"]))
        p, logz = segment_softmax(-(b.features @ (np.ones(K) * scale)), b.starts)
        np.testing.assert_allclose(np.add.reduceat(p, b.starts), 1.0, rtol=1e-12)
        assert np.all(np.isfinite(logz))


def test_gradient_vanishes_when_demos_match_expectation():
    # one cycle whose demo set is every policy: E_p[f] under uniform weights 0 equals the demo mean
    f = np.arange(5 * K, dtype=float).reshape(5, K)
    b = Batch(f, np.zeros(5), np.array([0]), np.arange(5), np.zeros(5, dtype=int))
    g, _ = gradient(np.zeros(K), b)
    np.testing.assert_allclose(g, 0, atol=1e-12)


def record_of(rng, n, m):
    return CycleRecord(
        rng.random((n, K)).astype(np.float32),
        rng.random(n).astype(np.float32),
        rng.random(n).astype(np.float32),
        rng.choice(n, m, replace=False).astype(np.int32) if m else np.zeros(0, np.int32),
        0,
        np.zeros(6, np.float32),
        0.1,
        0,
        0.5,
    )


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.integers(1, 40), st.integers(0, 3)), min_size=1, max_size=8), st.integers(0, 5))
def test_buffer_roundtrip_and_append(tmp_path, cycles, split):
    rng = np.random.default_rng(0)
    recs = [record_of(rng, n, min(m, n)) for n, m in cycles]
    p = tmp_path / f"b{len(cycles)}_{split}.h5"
    p.unlink(missing_ok=True)
    attrs = {"recording_weights": "[]", "config": "{}"}
    k = min(split, len(recs))
    with BufferWriter(p, attrs) as w:
        w.source_index("s", "d")
        for r in recs[:k]:
            w.append(r)
    with BufferWriter(p, attrs, resume=True) as w:  # append to an existing file
        for r in recs[k:]:
            w.append(r)
    b = read_buffer(p)
    assert b.n_cycles == len(recs)
    for c, r in enumerate(recs):
        sl = slice(b.offset[c], b.offset[c] + b.count[c])
        np.testing.assert_array_equal(b.features[sl], r.features)
        np.testing.assert_array_equal(b.demo_index[b.demo_offset[c] : b.demo_offset[c] + b.demo_count[c]], r.demo_index)


def test_buffer_reader_rejects_other_files(tmp_path):
    (tmp_path / "x.h5").write_bytes(b"\x89HDF not really")
    with pytest.raises(InputError, match="not a readable HDF5"):
        read_buffer(tmp_path / "x.h5")
    with h5py.File(tmp_path / "y.h5", "w") as f:
        f.attrs["schema"] = "drive-irl-replay-buffer"
        f.attrs["schema_version"] = 99
    with pytest.raises(InputError, match="schema version 99"):
        read_buffer(tmp_path / "y.h5")


@pytest.fixture(scope="module")
def tiny_scenario():
    return make("straight", 4, length_m=250.0)


def test_record_train_roundtrip(tmp_path, tiny_scenario):
    cfg = small_config(horizon_steps=4, substeps=5)
    w = random_weights(3)
    st_ = record([(tiny_scenario, None)], cfg, w, str(tmp_path / "b.h5"), max_cycles=12)
    b = read_buffer(tmp_path / "b.h5")
    assert b.n_cycles == 12 and st_.cycles == 12
    assert json.loads(b.attrs["recording_weights"]) == list(w.theta)
    assert b.has_demo.sum() >= 6
    res = train(
        [b],
        w,
        TrainConfig(epochs=15, batch_size=4, learning_rate=0.1, val_fraction=0.0, patience=0),
        out_dir=tmp_path / "t",
    )
    h = res.history
    assert h[-1]["train_ll"] > h[0]["train_ll"] and len(h) == 16
    assert np.isfinite(res.evd_reduction) and np.isfinite(res.evd_abs_reduction) and res.stop_reason
    back = load_weights(tmp_path / "t" / "weights.toml")
    assert back.scales is not None and min(back.theta) >= 0
    # same seed, same buffer -> bitwise identical weights
    res2 = train([b], w, TrainConfig(epochs=15, batch_size=4, learning_rate=0.1, val_fraction=0.0, patience=0))
    assert res2.weights.theta == res.weights.theta


def test_resumed_training_equals_an_uninterrupted_run(tmp_path, tiny_scenario):
    cfg = small_config()
    w = random_weights(5)
    record([(tiny_scenario, None)], cfg, w, str(tmp_path / "b.h5"), max_cycles=10)
    b = read_buffer(tmp_path / "b.h5")
    full = train([b], w, TrainConfig(epochs=8, batch_size=3, seed=2), out_dir=tmp_path / "full")
    train([b], w, TrainConfig(epochs=3, batch_size=3, seed=2), out_dir=tmp_path / "part")
    resumed = train([b], w, TrainConfig(epochs=8, batch_size=3, seed=2), out_dir=tmp_path / "part", resume=True)
    assert resumed.weights.theta == full.weights.theta
    assert [h["epoch"] for h in resumed.history] == list(range(9))
    with pytest.raises(InputError, match="nothing to resume"):
        train([b], w, TrainConfig(epochs=2), out_dir=tmp_path / "empty", resume=True)


def test_rerecording_adds_the_policy_sets_of_the_learned_reward_and_resumes_alike(tmp_path, tiny_scenario):
    """Every rerecord_every epochs the demonstrations are played again under the weights chosen so far and their
    policy sets join the training cycles (the patience count starts again there); a resumed run re-records
    under the stored weights and ends with the uninterrupted run's weights."""
    cfg = small_config()
    w = random_weights(5)
    jobs = [(tiny_scenario, None)]
    record(jobs, cfg, w, str(tmp_path / "b.h5"), max_cycles=8)
    b = read_buffer(tmp_path / "b.h5")
    calls = []

    def rerec(wt):
        calls.append(wt.theta)
        p = tmp_path / f"re{len(calls)}.h5"
        record(jobs, cfg, wt, str(p), max_cycles=8, overwrite=True)
        return [read_buffer(p)]

    tc = TrainConfig(epochs=7, batch_size=3, seed=2, rerecord_every=3, patience=0, val_fraction=0.0)
    full = train([b], w, tc, out_dir=tmp_path / "full", rerecord=rerec)
    assert full.rerecords == 2 and len(calls) == 2  # before epochs 4 and 7
    assert calls[0] != tuple(w.theta)
    n = [h["train_cycles"] for h in full.history]
    assert n[0] == n[3] < n[4] == n[6] < n[7] and n[4] - n[0] == n[7] - n[4] == b.has_demo.sum()
    assert [h["stale_epochs"] for h in full.history][4] == 0 == full.history[7]["stale_epochs"]
    train([b], w, replace(tc, epochs=5), out_dir=tmp_path / "part", rerecord=rerec)
    resumed = train([b], w, tc, out_dir=tmp_path / "part", rerecord=rerec, resume=True)
    assert resumed.weights.theta == full.weights.theta and resumed.rerecords == 2
    with pytest.raises(InputError, match="re-recorded its buffers"):
        train([b], w, tc, out_dir=tmp_path / "part", resume=True)
    eager = train([b], w, replace(tc, patience=1, min_ll_gain=10.0), rerecord=rerec)  # no stop before the last
    assert eager.rerecords == 2 and len(eager.history) - 1 == 7
    alone = train([b], w, replace(tc, patience=1, min_ll_gain=10.0))  # nothing to re-record with
    assert alone.rerecords == 0 and len(alone.history) - 1 == 1


def test_buffer_holds_each_cycles_own_policy_set(tmp_path, tiny_scenario):
    """Cycles are written in groups after later cycles ran: each must still hold its own policy set."""
    from drive_irl.irl.record import Playback, cycle_times

    cfg = small_config()
    w = random_weights(4)
    record([(tiny_scenario, None)], cfg, w, str(tmp_path / "b.h5"), max_cycles=6)
    b = read_buffer(tmp_path / "b.h5")
    demo = tiny_scenario.demonstrations[0]
    times = cycle_times(demo, cfg)
    pb = Playback(tiny_scenario, cfg)
    for c in (0, 2, 5):
        ps, _ = pb.cycle(demo, float(times[c]), c, w.as_array())
        sl = slice(b.offset[c], b.offset[c] + b.count[c])
        np.testing.assert_array_equal(b.features[sl], ps.features)
        np.testing.assert_array_equal(b.distance[sl], ps.distance)
    assert not np.array_equal(b.features[b.offset[0] : b.offset[0] + 5], b.features[b.offset[5] : b.offset[5] + 5])


def test_recording_is_reproducible(tmp_path, tiny_scenario):
    cfg = small_config()
    w = load_weights(configs_dir() / "weights" / "expert.toml")
    for name in ("a.h5", "b.h5"):
        record([(tiny_scenario, None)], cfg, w, str(tmp_path / name), max_cycles=4)
    a, b = read_buffer(tmp_path / "a.h5"), read_buffer(tmp_path / "b.h5")
    np.testing.assert_array_equal(a.features, b.features)
    np.testing.assert_array_equal(a.distance, b.distance)


def test_no_valid_demonstration_is_reported(tmp_path):
    rng = np.random.default_rng(0)
    with BufferWriter(
        tmp_path / "n.h5", {"recording_weights": "[]", "config": json.dumps(small_config().to_dict())}
    ) as w:
        w.append(record_of(rng, 10, 0))
    with pytest.raises(InputError, match="no cycle with a valid demonstration"):
        train([read_buffer(tmp_path / "n.h5")], random_weights(0))


def test_killed_recording_leaves_a_readable_buffer_that_train_accepts(tmp_path):
    sc_path = tmp_path / "s.json"
    cfgp = tmp_path / "p.toml"
    cfgp.write_text("[planner]\nbudget = 256\nactions_lon = 4\nactions_lat = 4\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    subprocess.run(
        [
            sys.executable,
            "-m",
            "drive_irl.cli.main",
            "scenario",
            "make",
            "straight",
            "--length",
            "800",
            "--out",
            sc_path,
        ],
        check=True,
        env=env,
        capture_output=True,
    )
    buf = tmp_path / "b.h5"
    proc = subprocess.Popen(
        [sys.executable, "-m", "drive_irl.cli.main", "record", "--scenario", sc_path, "--config", cfgp, "--out", buf]
        + ["--max-cycles", "150"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 120
    while time.time() < deadline:  # until the first cycles are committed (kernel compilation comes first)
        time.sleep(0.2)
        try:
            if buf.exists() and read_buffer(buf).n_cycles >= 1:
                break
        except Exception:  # noqa: BLE001  (the writer holds the file; try again)
            pass
    time.sleep(0.2)  # a few more cycles into the recording (on the CPU a planner a core plans them)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    b = read_buffer(buf)
    assert 1 <= b.n_cycles < 150, "the recording should have been killed mid-way"
    res = train([b], random_weights(0), TrainConfig(epochs=2))
    assert len(res.history) == 3
    resume = [sys.executable, "-m", "drive_irl.cli.main", "record", "--scenario", sc_path, "--config", cfgp]
    resume += ["--out", buf, "--resume"]
    # other recording parameters than the first run's are refused, the buffer untouched
    r = subprocess.run([*resume, "--max-cycles", "30"], env=env, capture_output=True, text=True)
    assert r.returncode == 1 and "cannot resume: its max_cycles differs" in r.stderr
    assert read_buffer(buf).n_cycles == b.n_cycles
    # --resume with the same parameters continues where it stopped
    r = subprocess.run([*resume, "--max-cycles", "150"], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert read_buffer(buf).n_cycles == 150


def test_evaluate_summarizes_reward_functions(tmp_path, tiny_scenario, capsys):
    from drive_irl.irl.evaluate import evaluate, summarize

    cfg = small_config(projection_yaw_weight_m=0.0)  # the distance is then the position term alone
    expert = load_weights(configs_dir() / "weights" / "expert.toml")
    ws = {"expert": expert, "random": random_weights(1), "irl_random": random_weights(2)}
    res = evaluate([(tiny_scenario, None)], cfg, ws, expert, max_cycles=5)
    s = summarize(res)
    for name in ws:
        r = s["reward_functions"][name]
        assert r["cycles"] == 5 and r["mean_optimal_distance"] >= 0 and r["std_optimal_distance"] >= 0
        assert r["mean_expected_distance"] > 0
    # the error along and across the human's heading: the distance lies between the larger part and their sum
    # (the parts from the selected policy driven again in float64, the distance from the kernels' float32)
    for name in (*ws, "constant_velocity", "ctrv"):
        d, al, ac = (res[name][k] for k in ("optimal_distance", "optimal_along", "optimal_across"))
        assert np.all(np.maximum(al, ac) <= d * 1.001 + 1e-3) and np.all(d <= (al + ac) * 1.001 + 1e-3), name
        assert s["reward_functions"][name]["mean_optimal_along"] == pytest.approx(al.mean())
    assert "optimal_along" not in res["oracle"] and "mean_optimal_along" not in s["reward_functions"]["oracle"]
    assert s["reductions"]["irl_random"]["vs"] == "random"
    red = s["reductions"]["irl_random"]["optimal_distance"]
    want = (
        1
        - s["reward_functions"]["irl_random"]["mean_optimal_distance"]
        / s["reward_functions"]["random"]["mean_optimal_distance"]
    )
    assert red == pytest.approx(want)
    # the baselines: on the same cycles; the oracle is the closest policy of any of the three sets
    assert s["baselines"] == ["constant_velocity", "ctrv", "oracle"]
    best = np.minimum.reduce([res[n]["optimal_distance"] for n in ws])
    assert np.all(res["oracle"]["optimal_distance"] <= best + 1e-12)
    assert all(s["reward_functions"][b]["cycles"] == 5 for b in s["baselines"])
    ev = {n: s["reward_functions"][n]["mean_expected_expert_value"] for n in ws}
    assert all(v < 0 for v in ev.values())  # V = -theta . f with theta, f >= 0
    # the same cycles for every reward function, one row each in per_cycle.csv
    for n in ws:
        np.testing.assert_array_equal(res[n]["t"], res["expert"]["t"])
    lo, hi = s["reductions"]["irl_random"]["optimal_distance_ci"]
    assert lo == pytest.approx(red) and hi == pytest.approx(red)  # one demonstration: no spread to resample
    assert s["cycles_left_out"] == 0 and set(s["per_scenario"]) == {tiny_scenario.id}
    from drive_irl.irl.evaluate import write_per_cycle

    write_per_cycle(tmp_path / "per_cycle.csv", res)
    lines = (tmp_path / "per_cycle.csv").read_text().splitlines()
    assert lines[0] == (
        "scenario,demonstration,cycle,t,expert_distance,random_distance,irl_random_distance,"
        "constant_velocity_distance,ctrv_distance,oracle_distance,expert_along,expert_across,random_along,"
        "random_across,irl_random_along,irl_random_across,constant_velocity_along,constant_velocity_across,"
        "ctrv_along,ctrv_across"
    )
    assert len(lines) == 6


@pytest.mark.parametrize("sizes", [(64,) * 20, (64, 3, 40, 64, 2, 17) * 3])
def test_padded_feature_major_blocks_give_the_same_statistics(rng, sizes):
    """The fast path over (K, n) blocks padded to one shape equals the (n, K) segments, for cycles of one size
    and of unequal sizes (a padded policy weighs nothing); sub-batches of it too; the gradient equals its
    definition."""
    from drive_irl.irl import maxent

    b = random_batch(rng, sizes=sizes)
    b.features = b.features.astype(np.float32)
    theta = rng.uniform(0, 1, K)
    plain = cycle_stats(theta, b)
    fb = Batch(
        b.features,
        b.distance,
        b.starts,
        b.demo_rows,
        b.demo_cycle,
        *maxent.padded_blocks(b.features, b.distance, b.starts),
    )
    assert fb.padded.shape == (len(sizes), K, max(sizes))
    blocked = cycle_stats(theta, fb)
    for k in ("e_f", "f_d", "ll", "evd", "ed", "od"):
        np.testing.assert_allclose(blocked[k], plain[k], rtol=2e-5, atol=1e-6, err_msg=k)
    values = -(b.features @ theta.astype(np.float32))
    ends = np.append(b.starts[1:], len(values))
    best = [b.distance[r + np.argmax(values[r:e])] for r, e in zip(b.starts, ends, strict=True)]
    np.testing.assert_array_equal(plain["od"], best)  # the distance of each cycle's optimal policy
    part, alone = maxent.sub_batch(fb, 4, 9), maxent.sub_batch(b, 4, 9)
    for k in ("e_f", "ll", "ed"):
        np.testing.assert_allclose(cycle_stats(theta, part)[k], cycle_stats(theta, alone)[k], rtol=2e-5, atol=1e-6)
    g, _ = gradient(theta, fb)
    st = cycle_stats(theta, fb)
    np.testing.assert_allclose(
        g, (st["m"][:, None] * (st["e_f"] - st["f_d"])).sum(axis=0) / st["m"].sum(), rtol=1e-5, atol=1e-7
    )


def policy_set_buffer(features: np.ndarray, distance: np.ndarray, counts: list[int]):
    """A buffer of policy sets alone (features (n, K), distances (n,), policies per cycle), for diagnose."""
    from drive_irl.irl.buffer import Buffer

    c = len(counts)
    z = np.zeros(c)
    return Buffer(
        path=Path("fake.h5"),
        features=features.astype(np.float32),
        distance=distance.astype(np.float32),
        value=np.zeros(len(distance), np.float32),
        offset=np.cumsum([0, *counts[:-1]]),
        count=np.array(counts),
        demo_offset=np.zeros(c, np.int64),
        demo_count=np.zeros(c, np.int64),
        demo_index=np.zeros(0, np.int32),
        selected=z,
        start_state=np.zeros((c, 6)),
        t=z,
        source=z,
        best_distance=z,
        fallback=z,
        attrs={
            "config": json.dumps({"planner": {"horizon_steps": 1, "transition_s": 1.0}}),
            "recording_weights": json.dumps([1.0] * K),
        },
        sources=[],
    )


def test_diagnose_finds_the_planted_reward_on_its_own_policy_sets(rng):
    """On synthetic policy sets where the human's policy is the optimum of hidden weights, the search reaches
    distance 0 on fitted and held-out cycles, and the figures order: best policy <= ceiling <= the others."""
    from drive_irl.config import set_mask
    from drive_irl.irl.diagnose import PolicySets, diagnose

    hidden = rng.uniform(0.2, 1.0, K) * set_mask("base")
    n_cyc, n = 30, 50
    feats = rng.gamma(2.0, 1.0, (n_cyc, n, K))
    best = np.argmin(feats @ hidden, axis=1)
    dist = rng.uniform(0.5, 2.0, (n_cyc, n))
    dist[np.arange(n_cyc), best] = 0.0  # the human drove the hidden optimum

    buf = policy_set_buffer(feats.reshape(-1, K), dist.reshape(-1), [n] * n_cyc)
    ps = PolicySets([buf])
    assert ps.best_distance() == 0.0
    assert ps.optimal_distance(hidden) == 0.0
    r = diagnose([buf], {}, iterations=1500, seed=0, feature_set="base")
    c = r["linear_ceiling"]
    assert r["best_policy_distance"] <= c["all_distance"] <= r["optimal_distance"]["recording"]
    assert c["fit_distance"] < 0.25 * r["optimal_distance"]["recording"]


def test_diagnose_restarts_keep_the_best_climb(rng):
    """--restarts: the first climb is the single search's own (same seed, same steps), so N climbs end at most
    where one does; progress counts the steps of all of them."""
    from drive_irl.config import set_mask
    from drive_irl.irl.diagnose import PolicySets, search

    hidden = rng.uniform(0.2, 1.0, K) * set_mask("base")
    feats = rng.gamma(2.0, 1.0, (40, 30, K))
    dist = rng.uniform(0.5, 2.0, (40, 30))
    dist[np.arange(40), np.argmin(feats @ hidden, axis=1)] = 0.0
    ps = PolicySets([policy_set_buffer(feats.reshape(-1, K), dist.reshape(-1), [30] * 40)])
    rows = np.arange(40)
    start = [np.ones(K)]
    one = ps.optimal_distance(search(ps, start, rows, 40, 3, feature_set="base"), rows)
    seen = []
    many = search(ps, start, rows, 40, 3, lambda i, n: seen.append((i, n)), feature_set="base", restarts=5)
    assert ps.optimal_distance(many, rows) <= one
    assert seen[-1] == (200, 200) and len(seen) == 200
    assert np.all(many[set_mask("base") == 0] == 0) and many.max() == 1.0


def test_diagnose_profiles_the_features_of_the_optimal_and_the_closest_policy(rng):
    """diagnose's feature profile: the closest policy's, each weights' optimal policy's and the set's mean features
    (against a direct computation, padding never counted); a reward that overweighs jerk_lon picks policies
    smoother than the human's, and feature_gaps names jerk_lon first."""
    from drive_irl.irl.diagnose import PolicySets, diagnose, feature_gaps
    from drive_irl.layout import FEATURE_INDEX, FEATURE_NAMES

    counts = [7, 12, 9]
    feats = [rng.gamma(2.0, 1.0, (n, K)) for n in counts]
    dists = [rng.uniform(0.5, 2.0, n) for n in counts]
    j = FEATURE_INDEX["jerk_lon"]
    for f, d in zip(feats, dists, strict=True):
        f[np.argmin(d), j] = 3.0 * f[:, j].max()  # the human's policy is the jerkiest of its set
    buf = policy_set_buffer(np.concatenate(feats), np.concatenate(dists), counts)
    smooth = np.zeros(K)
    smooth[j] = 1.0
    from drive_irl.config import Weights

    r = diagnose([buf], {"smooth": Weights.from_array(smooth)}, iterations=0, seed=0, feature_set="base")
    prof = r["features"]
    f32 = [f.astype(np.float32).astype(np.float64) for f in feats]
    d32 = [d.astype(np.float32) for d in dists]
    closest = np.mean([f[np.argmin(d)] for f, d in zip(f32, d32, strict=True)], axis=0)
    optimal = np.mean([f[np.argmin(f[:, j])] for f in f32], axis=0)
    np.testing.assert_allclose([prof["closest_policy"][k] for k in FEATURE_NAMES], closest, rtol=1e-12)
    np.testing.assert_allclose([prof["optimal"]["smooth"][k] for k in FEATURE_NAMES], optimal, rtol=1e-12)
    np.testing.assert_allclose(
        [prof["policy_set_mean"][k] for k in FEATURE_NAMES], np.mean([f.mean(0) for f in f32], axis=0), rtol=1e-12
    )
    np.testing.assert_allclose(
        [prof["policy_set_spread"][k] for k in FEATURE_NAMES], np.mean([f.std(0) for f in f32], axis=0), rtol=1e-12
    )
    name, opt, close, _ = feature_gaps(prof, "smooth")[0]
    assert name == "jerk_lon" and opt < close
    assert PolicySets([buf]).n == len(counts)


def test_demo_runs_end_to_end_and_writes_the_summary_schema(tmp_path):
    """A tiny demo: the four synthetic segment types, the four reward functions, the training figures, the
    feature ceiling, and a report whose every picture exists."""
    from drive_irl.experiments.runs import DemoSettings, run_demo

    st = DemoSettings(
        straight_m=150.0,
        curvy_m=150.0,
        urban_m=150.0,
        traffic_m=200.0,
        max_cycles=6,
        eval_cycles=6,
        stride=3,
        train=TrainConfig(epochs=3),
        real=False,
        random_seeds=(3, 4),
    )
    s = run_demo(tmp_path, cfg=small_config(), settings=st, log=lambda _m: None)
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert set(saved["segments"]) == {"straight", "curvy", "urban", "traffic"}
    for kind in ("straight", "curvy", "urban", "traffic"):
        rf = saved["segments"][kind]["reward_functions"]
        learned = {"irl_random_3", "irl_random_4", "irl_expert", "sit_expert"}
        assert set(rf) == {"random_3", "random_4", "expert"} | learned | set(BASELINES)
        assert saved["segments"][kind]["baselines"] == list(BASELINES)
        oracle = rf["oracle"]["mean_optimal_distance"]
        assert all(oracle <= r["mean_optimal_distance"] + 1e-9 for n, r in rf.items() if n not in BASELINES)
        assert all(r["cycles"] > 0 and r["mean_optimal_distance"] >= 0 for r in rf.values())
        red = saved["segments"][kind]["reductions"]
        assert set(red) == learned and red["sit_expert"]["vs"] == "irl_expert"
        assert set(saved["training"][kind]) == set(red)
        assert all(
            len(t["optimal_distance_m"]) == 2 and min(t["optimal_distance_m"]) >= 0
            for n, t in saved["training"][kind].items()
            if n.startswith("irl_")
        )
        sit = saved["training"][kind]["sit_expert"]  # chosen on the segment's last stretch: never worse there
        assert (
            sit["val_od_m"][1] <= sit["val_od_m"][0] + 1e-12 and (tmp_path / kind / "model_sit_expert.toml").is_file()
        )
        sp = saved["segments"][kind]["random_seeds"]
        assert sp["seeds"] == [3, 4]
        d = [rf["random_3"]["mean_optimal_distance"], rf["random_4"]["mean_optimal_distance"]]
        assert sp["random"] == {"mean": np.mean(d), "min": min(d), "max": max(d)}
        r = [red["irl_random_3"]["optimal_distance"], red["irl_random_4"]["optimal_distance"]]
        assert sp["reduction"]["min"] == min(r) and sp["reduction"]["max"] == max(r)
        pooled = sp["pooled"]
        lo, hi = pooled["optimal_distance_ci"]
        assert (
            lo - 1e-9 <= pooled["optimal_distance"] <= hi + 1e-9
            and min(r) - 1e-9 <= pooled["optimal_distance"] <= max(r) + 1e-9
        )
        fc = saved["feature_ceiling"][kind]
        assert fc["best_policy_distance"] <= fc["linear_ceiling"]["all_distance"] + 1e-9
        assert set(fc["features"]["optimal"]) >= {"expert", "irl_expert"}
    assert s["elapsed_s"] > 0
    report = (tmp_path / "report.md").read_text()
    import re

    pics = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)
    assert len(pics) >= 8 and all((tmp_path / p).is_file() for p in pics)
    assert "irl_expert's optimal policy against the closest" in report


def test_signed_evd_is_the_gradient_along_theta(rng):
    """sum_c m_c EVD_c / sum_c m_c = -theta . grad L: at the likelihood optimum (or a projected one) the
    demonstration-weighted signed EVD is zero, while its per-cycle magnitude need not be."""
    b = random_batch(rng)
    theta = rng.uniform(0.1, 1.0, K)
    st = cycle_stats(theta, b)
    g, _ = gradient(theta, b)
    np.testing.assert_allclose((st["m"] @ st["evd"]) / st["m"].sum(), -theta @ g, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(st["evd_abs"], np.abs(st["evd"]))


def test_history_of_an_older_build_reads_with_nan_for_the_new_columns(tmp_path):
    from drive_irl.irl.train import read_history

    old = (
        "epoch,train_evd,train_ed,train_ll,val_evd,val_ed,val_ll,grad_norm,train_cycles,val_cycles\n"
        "0,1.5,1.2,-5.0,1.4,1.1,-4.9,nan,10,2\n"
    )
    (tmp_path / "history.csv").write_text(old)
    rows = read_history(tmp_path / "history.csv")
    assert rows[0]["train_evd"] == 1.5 and rows[0]["train_cycles"] == 10
    assert np.isnan(rows[0]["train_evd_abs"]) and np.isnan(rows[0]["val_evd_abs"]) and np.isnan(rows[0]["val_od"])


def test_training_stops_by_its_logged_rule(tmp_path, tiny_scenario):
    """The stopping rule reads only the history: no progress for `patience` epochs, or a small gradient, ends
    training early and says why; history.csv logs the patience counter and the |EVD| change of every epoch."""
    from drive_irl.irl.train import read_history

    record([(tiny_scenario, None)], small_config(), random_weights(3), str(tmp_path / "b.h5"), max_cycles=10)
    b = read_buffer(tmp_path / "b.h5")
    w = random_weights(0)
    slow = train([b], w, TrainConfig(epochs=50, patience=3, min_ll_gain=10.0), out_dir=tmp_path / "p")
    assert len(slow.history) - 1 == 3 and "log-likelihood rose by less than 10" in slow.stop_reason
    rows = read_history(tmp_path / "p" / "history.csv")
    assert [r["stale_epochs"] for r in rows] == [0.0, 1.0, 2.0, 3.0]
    assert np.isnan(rows[0]["evd_abs_change"])
    # the optimal policy's distance: at epoch 0 the distance of the closest-valued policy under the initial weights
    cycles = [(f, d / b.horizon_s) for f, d, di in b.valid_cycles() if len(di)]
    assert rows[0]["val_cycles"] == 0 and rows[0]["train_cycles"] == len(cycles)  # one car: every cycle trains
    od0 = np.mean([d[np.argmax(-(f.astype(np.float64) @ w.theta))] for f, d in cycles])
    assert rows[0]["train_od"] == pytest.approx(od0, rel=1e-4) and np.isnan(rows[0]["val_od"])
    assert all(np.isfinite(r["train_od"]) and r["train_od"] >= 0 for r in rows)
    np.testing.assert_allclose(
        rows[2]["evd_abs_change"], rows[2]["train_evd_abs"] - rows[1]["train_evd_abs"], rtol=1e-4, atol=1e-6
    )
    flat = train([b], w, TrainConfig(epochs=50, grad_tol=100.0))
    assert len(flat.history) - 1 == 1 and flat.stop_reason.startswith("converged: gradient norm")
    full = train([b], w, TrainConfig(epochs=4, patience=0, grad_tol=0.0))
    assert len(full.history) - 1 == 4 and full.stop_reason == "epoch limit (4)"


def test_train_config_is_validated_like_the_planner_config(tmp_path):
    from drive_irl.config import load_train_config
    from drive_irl.errors import ConfigError

    p = tmp_path / "t.toml"
    p.write_text("[train]\nepochs = 5\nnonnegative = false\n")
    tc = load_train_config(p, batch_size=4, seed=None)
    assert (tc.epochs, tc.batch_size, tc.nonnegative, tc.patience) == (5, 4, False, TrainConfig().patience)
    for text, match in (
        ("[train]\nepochs = 0\n", r"\[train\] epochs: 0 is out of range"),
        ("[train]\nlr = 1\n", "unknown key"),
        ("[train]\nnonnegative = 1\n", "true or false"),
        ("[planner]\n", r"exactly one table \[train\]"),
    ):
        p.write_text(text)
        with pytest.raises(ConfigError, match=match):
            load_train_config(p)


def test_weights_out_of_range_are_refused_and_divergence_stops_training(tmp_path, tiny_scenario, monkeypatch):
    """A weight of 1e39 is refused where weights are read; training whose weights leave the range stops with an
    error and leaves the last good epoch's files."""
    from drive_irl.config import WEIGHT_MAX
    from drive_irl.errors import ConfigError

    p = tmp_path / "w.toml"
    big = random_weights(0).to_toml().replace("velocity_deviation = ", "velocity_deviation = 1e39  # ", 1)
    p.write_text(big)
    with pytest.raises(ConfigError, match=r"velocity_deviation: 1e\+39 is out of range"):
        load_weights(p)
    record([(tiny_scenario, None)], small_config(), random_weights(3), str(tmp_path / "b.h5"), max_cycles=8)
    b = read_buffer(tmp_path / "b.h5")
    from drive_irl.irl import train as train_module

    monkeypatch.setattr(train_module.Adam, "step", lambda self, theta, g, nonneg=True: theta * 1e40)  # a blow-up
    with pytest.raises(InputError, match="training diverged at epoch 1"):
        train([b], random_weights(0), TrainConfig(epochs=5, patience=0), out_dir=tmp_path / "t")
    assert len(read_history_rows(tmp_path / "t" / "history.csv")) == 1  # epoch 0, whole
    assert max(load_weights(tmp_path / "t" / "weights.toml").theta) <= WEIGHT_MAX


def read_history_rows(path):
    from drive_irl.irl.train import read_history

    return read_history(path)


def test_resume_refuses_another_road_of_the_same_id_and_another_stride(tmp_path, tiny_scenario):
    cfg, w, out = small_config(), random_weights(1), str(tmp_path / "b.h5")
    record([(tiny_scenario, None)], cfg, w, out, max_cycles=3)
    with pytest.raises(InputError, match="scenario 'straight-4' differs from the one recorded"):
        record([(tiny_scenario.shifted(0.0, 1.0), None)], cfg, w, out, resume=True, max_cycles=3)
    with pytest.raises(InputError, match="its stride differs"):
        record([(tiny_scenario, None)], cfg, w, out, resume=True, stride=2, max_cycles=3)
    assert read_buffer(out).n_cycles == 3
    st = record([(tiny_scenario, None)], cfg, w, out, resume=True, max_cycles=3)
    assert st.skipped_resume == 3 and st.cycles == 0


def test_bootstrap_interval_over_demonstrations_has_the_known_answer(rng):
    """Exact ratios give a zero-width interval; for many independent demonstrations the interval matches the
    normal approximation of a ratio of means (delta method)."""
    from drive_irl.irl.evaluate import bootstrap_reduction

    g = np.repeat(np.arange(40), 25)
    b = rng.uniform(1.0, 2.0, len(g))
    lo, hi = bootstrap_reduction(0.6 * b, b, g)
    assert lo == pytest.approx(0.4) and hi == pytest.approx(0.4)
    # per-demonstration ratios scattered around 0.7: the interval of 1 - sum(a) / sum(b)
    n_demo = 400
    g = np.repeat(np.arange(n_demo), 10)
    b = np.ones(len(g))
    ratio = np.repeat(rng.normal(0.7, 0.2, n_demo), 10)
    lo, hi = bootstrap_reduction(ratio * b, b, g, n_boot=4000)
    se = np.std(ratio[::10], ddof=1) / np.sqrt(n_demo)
    mid = 1.0 - ratio.mean()
    assert lo == pytest.approx(mid - 1.96 * se, abs=0.25 * 1.96 * se)
    assert hi == pytest.approx(mid + 1.96 * se, abs=0.25 * 1.96 * se)
    # resampling cycles instead of demonstrations would be far narrower: the grouping matters
    lo_c, hi_c = bootstrap_reduction(ratio * b, b, np.arange(len(g)), n_boot=4000)
    assert (hi_c - lo_c) < 0.5 * (hi - lo)


def test_no_playable_demonstration_names_the_scenario(tmp_path, tiny_scenario):
    cfg = small_config(horizon_steps=32, transition_s=5.0)  # a 160 s horizon: longer than every drive
    with pytest.raises(InputError, match=r"horizon \(160.0 s\) in scenario 'straight-4' \(1 demonstration\(s\), "):
        record([(tiny_scenario, None)], cfg, random_weights(0), str(tmp_path / "b.h5"))


def test_resumed_training_must_keep_the_first_runs_settings(tmp_path, tiny_scenario):
    """train.toml records the [train] table; resuming with another learning rate is refused, with more epochs
    allowed."""
    from drive_irl.config import load_train_config

    record([(tiny_scenario, None)], small_config(), random_weights(3), str(tmp_path / "b.h5"), max_cycles=8)
    b = read_buffer(tmp_path / "b.h5")
    cfg = TrainConfig(epochs=2, batch_size=3, patience=0)
    train([b], random_weights(0), cfg, out_dir=tmp_path / "t")
    assert load_train_config(tmp_path / "t" / "train.toml") == cfg
    with pytest.raises(InputError, match=r"cannot resume: \[train\] learning_rate was 0.05, now 0.1"):
        train(
            [b],
            random_weights(0),
            TrainConfig(epochs=4, batch_size=3, patience=0, learning_rate=0.1),
            out_dir=tmp_path / "t",
            resume=True,
        )
    res = train(
        [b], random_weights(0), TrainConfig(epochs=4, batch_size=3, patience=0), out_dir=tmp_path / "t", resume=True
    )
    assert len(res.history) == 5


def test_validation_holds_out_whole_cars_and_the_weights_are_the_epoch_it_prefers(tmp_path):
    cycles = [(None, None, None, f"s/car{i % 7}") for i in range(70)]
    tr, va = split_by_car(cycles, 0.3, seed=0)
    cars_tr, cars_va = {cycles[i][3] for i in tr}, {cycles[i][3] for i in va}
    assert cars_tr and cars_va and not cars_tr & cars_va and sorted(tr + va) == list(range(70))
    assert 0.2 <= len(va) / 70 <= 0.45
    assert split_by_car([(0, 0, 0, "s/a")] * 5, 0.3, seed=0)[1] == []  # one car: no validation
    # a buffer of 6 cars (sources), 10 cycles each
    rng = np.random.default_rng(1)
    attrs = {"recording_weights": "[]", "config": json.dumps(small_config().to_dict())}
    with BufferWriter(tmp_path / "c.h5", attrs) as w:
        for c in range(60):
            w.append(replace(record_of(rng, 30, 2), source=c % 6))
    res = train(
        [read_buffer(tmp_path / "c.h5")],
        random_weights(0),
        TrainConfig(epochs=12, batch_size=8, learning_rate=0.3, val_fraction=0.3, patience=0),
        out_dir=tmp_path / "t",
    )
    val = [h["val_ed"] for h in res.history]
    assert res.history[0]["val_cycles"] == 20 and res.chosen_epoch == int(np.argmin(val))
    back = load_weights(tmp_path / "t" / "weights.toml")
    np.testing.assert_allclose(back.theta, res.weights.theta, rtol=1e-6)


def test_extrapolation_baselines_score_a_driver_who_keeps_speed_and_turn_rate_as_zero_and_split_the_error():
    from drive_irl.irl.evaluate import error_split, extrapolate, extrapolation_distance
    from drive_irl.world.odometry import Odometry

    cfg = small_config()
    t = np.linspace(0.0, 12.0, 121)
    v, w = 12.0, 0.08  # a circle of radius 150 m at 12 m/s
    yaw = 0.3 + w * t
    circle = {"t": t, "x": v / w * np.sin(yaw), "y": -v / w * np.cos(yaw), "yaw": yaw, "v": np.full_like(t, v)}
    circle["delta"] = np.full_like(t, np.arctan(w * cfg.vehicle.wheelbase_m / v))
    od = od_circle = Odometry.from_columns(circle, "circle")
    assert extrapolation_distance(od, 2.0, cfg, turn=True) < 1e-3
    cv = extrapolation_distance(od, 2.0, cfg, turn=False)
    # straight on from the circle: the gap to the arc's point at the same time, plus the yaw term
    pc = cfg.planner
    tau = pc.transition_s / pc.substeps * np.arange(1, pc.horizon_steps * pc.substeps + 1)
    r = v / w
    gap = np.hypot(v * tau - r * np.sin(w * tau), r * (1 - np.cos(w * tau)))
    yaw_term = pc.projection_yaw_weight_m * (w * tau) ** 2
    gap += yaw_term
    want = np.sum(pc.projection_discount**tau * gap) * pc.transition_s / pc.substeps / pc.horizon_s
    want_yaw = np.sum(pc.projection_discount**tau * yaw_term) * pc.transition_s / pc.substeps / pc.horizon_s
    assert cv == pytest.approx(want, rel=1e-3)
    line = {k: (t if k == "t" else 5.0 * t if k == "x" else np.zeros_like(t)) for k in ("t", "x", "y", "yaw")}
    od = Odometry.from_columns({**line, "v": np.full_like(t, 5.0), "delta": np.zeros_like(t)}, "line")
    assert extrapolation_distance(od, 1.0, cfg, turn=False) < 1e-9
    # a driver who brakes on a straight line: constant velocity is off along the heading only, by the
    # integral of 0.5 b tau^2; around the circle CV's error splits into both parts
    b = 1.0
    brake = {"t": t, "x": 15.0 * t - 0.5 * b * t**2, "y": np.zeros_like(t), "yaw": np.zeros_like(t)}
    od = Odometry.from_columns({**brake, "v": 15.0 - b * t, "delta": np.zeros_like(t)}, "brake")
    along, across = error_split(*extrapolate(od, 2.0, cfg, turn=False)[:2], od, 2.0, cfg)
    want = np.sum(pc.projection_discount**tau * 0.5 * b * tau**2) * pc.transition_s / pc.substeps / pc.horizon_s
    assert along == pytest.approx(want, rel=1e-6) and across < 1e-9
    along, across = error_split(*extrapolate(od_circle, 2.0, cfg, turn=False)[:2], od_circle, 2.0, cfg)
    assert along > 0 and across > 0 and max(along, across) <= cv <= along + across + want_yaw


def test_prior_chosen_on_validation_and_unidentified_weights_reported(tmp_path, tiny_scenario):
    """With the style set a straight road never curves: the curve features do not vary within any policy set, so
    the data do not identify their weights; the L2 prior takes them towards 0, the search over its strength
    writes prior.csv, and learning leaves every weight outside the set at 0."""
    from drive_irl.layout import FEATURE_INDEX, FEATURE_SETS

    cfg = small_config(horizon_steps=4, substeps=5)
    record([(tiny_scenario, None)], cfg, random_weights(3, "style"), str(tmp_path / "b.h5"), max_cycles=16)
    record([(make("straight", 5, length_m=250.0), None)], cfg, random_weights(3, "style"), str(tmp_path / "v.h5"))
    b, val = read_buffer(tmp_path / "b.h5"), [read_buffer(tmp_path / "v.h5")]
    init = random_weights(0, "style")
    res = train([b], init, TrainConfig(epochs=6, patience=0, l2=0.1), out_dir=tmp_path / "t", validation=val)
    assert res.weights.feature_set == "style" and {"curve_inside", "curve_outside"} <= set(res.unidentified)
    tried = [a for a, _ in res.prior_search]
    assert sorted(tried) == [0.0, 0.01, 0.1, 1.0] and res.l2 in tried
    rows = (tmp_path / "t" / "prior.csv").read_text().splitlines()
    assert rows[0] == "l2,val_ed,chosen" and len(rows) == 5 and sum(int(r[-1]) for r in rows[1:]) == 1
    i = FEATURE_INDEX["curve_inside"]
    strong = train([b], init, TrainConfig(epochs=6, patience=0, l2=1.0, l2_search=False))
    weak = train([b], init, TrainConfig(epochs=6, patience=0, l2=0.0, l2_search=False))
    assert strong.weights.theta[i] < 0.8 * weak.weights.theta[i]
    base = train([b], random_weights(0), TrainConfig(epochs=3, patience=0, l2_search=False))
    outside = [n for n in FEATURE_SETS["style"] if n not in FEATURE_SETS["base"]]
    assert all(base.weights.theta[FEATURE_INDEX[n]] == 0 for n in outside)


def test_the_prior_search_side_by_side_is_each_strength_trained_alone(tmp_path, tiny_scenario, monkeypatch):
    """With re-recording the strengths train side by side (one epochs call an epoch for all still training):
    each one's validation ED is that of its own train_once run, and the winner trains with re-recording."""
    from drive_irl.irl import train as tr

    cfg = small_config(horizon_steps=4, substeps=5)
    w = random_weights(3)
    jobs = [(tiny_scenario, None)]
    record(jobs, cfg, w, str(tmp_path / "b.h5"), max_cycles=12)
    record([(make("straight", 5, length_m=250.0), None)], cfg, w, str(tmp_path / "v.h5"))
    b, val = read_buffer(tmp_path / "b.h5"), [read_buffer(tmp_path / "v.h5")]
    tc = TrainConfig(epochs=8, batch_size=4, seed=1, l2=0.1, rerecord_every=4, min_ll_gain=1e-3, patience=2)
    calls = []
    epochs = tr.HostCycles.epochs
    monkeypatch.setattr(tr.HostCycles, "epochs", lambda self, th, *a: calls.append(len(th)) or epochs(self, th, *a))
    res = train([b], w, tc, rerecord=rerecorder(jobs, cfg, tmp_path / "rr.h5", max_cycles=12), validation=val)
    assert calls[0] == 4 and res.rerecords == 1
    for l2, ed in res.prior_search:
        one = tr.train_once([b], w, replace(tc, l2=l2, l2_search=False), validation=val)
        assert one.history[one.chosen_epoch]["val_ed"] == ed
    assert res.l2 == min(res.prior_search, key=lambda t: t[1])[0]


def test_diagnose_searches_the_feature_set_the_buffers_were_recorded_with(tmp_path, tiny_scenario, capsys):
    from drive_irl.config import FeatureConfig

    from .conftest import run_cli

    base = small_config(horizon_steps=4, substeps=5)
    for name, fs in (("s.h5", "style"), ("t.h5", "traffic")):
        cfg = replace(base, features=FeatureConfig(set=fs))
        record([(tiny_scenario, None)], cfg, random_weights(3, fs), str(tmp_path / name), max_cycles=6)
    runs = {"style": ["s.h5"], "traffic": ["s.h5", "t.h5"], "base": ["t.h5", "--feature-set", "base"]}
    for want, args in runs.items():
        out = tmp_path / f"{want}.json"
        argv = [tmp_path / a if a.endswith(".h5") else a for a in args]
        code, _, err = run_cli(["diagnose", *argv, "--iterations", "3", "--out", out], capsys)
        assert code == 0, err
        assert json.loads(out.read_text())["linear_ceiling"]["feature_set"] == want  # the widest where they differ


def test_likelihood_kernel_matches_numpy_on_cycles_of_unequal_sizes(rng):
    """kernels/likelihood.py through irl.device (Warp's CPU backend) against maxent's NumPy statistics, the
    gradient of a run of cycles, the Fisher diagonal and an epoch of Adam steps (L2 prior, mask, projection);
    the same every launch; a set grown from a base holds what a fresh upload does."""
    from drive_irl.irl.device import DeviceCycles
    from drive_irl.irl.maxent import Adam, fisher_diagonal
    from drive_irl.irl.train import HostCycles, make_cycle_set

    sizes = (50, 7, 64, 33, 100, 12, 90)  # lanes without policies, with one and with two
    cycles = [
        (rng.gamma(2, 1, (n, K)).astype(np.float32), rng.uniform(0, 2, n), rng.choice(n, 2, replace=False), str(i))
        for i, n in enumerate(sizes)
    ]
    scales = rng.uniform(0.5, 2.0, K)
    cs = make_cycle_set(cycles, scales)
    dc = DeviceCycles(cycles, scales, "cpu")
    store = dc.feats.numpy()
    for i, n in enumerate(sizes):  # cycle after cycle, feature-major, as the padded blocks hold them
        r, q = int(dc.rows[i]), int(dc.q[i])
        np.testing.assert_array_equal(store[r : r + K * q].reshape(K, -1)[:, :n], cs.padded[i, :, :n])
    theta = rng.uniform(0, 1, K)
    got, want = dc.stats(theta), cycle_stats(theta, cs.all())
    for k in ("e_f", "f_d", "m", "ll", "evd", "evd_abs", "ed", "od"):
        np.testing.assert_allclose(got[k], want[k], rtol=2e-6, atol=1e-5, err_msg=k)
    best = [c[1][np.argmax(-((c[0] / scales).astype(np.float32) @ theta))] for c in cycles]  # the optimal policy's
    np.testing.assert_allclose(want["od"], best, rtol=1e-6)
    np.testing.assert_allclose(dc.gradient(theta, 2, 6), gradient(theta, cs.batch(2, 6))[0], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(dc.fisher_diagonal(theta), fisher_diagonal(theta, cs.all()), rtol=1e-5, atol=1e-6)
    again = dc.stats(theta)
    assert all(np.array_equal(again[k], got[k]) for k in got)
    mask = np.ones(K)
    mask[3] = 0.0
    pairs = [(2, 5), (0, 2), (5, 7), (1, 4)]
    runs, start = [], np.abs(theta - 0.5)
    for cycles_of in (dc, HostCycles(cycles, scales)):
        opt = Adam(0.05)
        th, gs = cycles_of.epoch(start, opt, pairs, 0.01, mask, True)
        runs.append((th, gs, opt.m, opt.v, opt.t))
    for a, b in zip(*runs, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    assert runs[0][0][3] == start[3] and np.all(runs[0][0] >= 0) and np.any(runs[0][0] == 0)  # masked, projected
    # three weight vectors side by side: each as it trains alone, to the last bit
    starts, l2s = np.stack([start, start[::-1], 0.5 * start]), [0.01, 0.0, 0.1]
    opts = [Adam(0.05) for _ in l2s]
    th3, gs3 = dc.epochs(starts, opts, pairs, l2s, mask, True)
    for i, l2 in enumerate(l2s):
        alone = Adam(0.05)
        th, gs = dc.epoch(starts[i], alone, pairs, l2, mask, True)
        np.testing.assert_array_equal(th3[i], th)
        np.testing.assert_array_equal(gs3[i], gs)
        np.testing.assert_array_equal(opts[i].m, alone.m)
        assert opts[i].t == alone.t
    th2, _ = dc.epochs(starts[1:], [Adam(0.05), Adam(0.05)], pairs, l2s[1:], mask, True)  # fewer than before
    np.testing.assert_array_equal(th2, th3[1:])
    host3, _ = HostCycles(cycles, scales).epochs(starts, [Adam(0.05) for _ in l2s], pairs, l2s, mask, True)
    np.testing.assert_allclose(host3, th3, rtol=1e-5, atol=1e-7)
    base = DeviceCycles(cycles[:4], scales, "cpu")
    grown = DeviceCycles(cycles, scales, "cpu", base)
    for name in ("feats", "dist", "rows_dev", "drows_dev", "counts", "demos", "f_demo_dev"):
        np.testing.assert_array_equal(getattr(grown, name).numpy(), getattr(dc, name).numpy(), err_msg=name)


def test_a_training_set_larger_than_the_gpu_s_free_memory_is_a_clear_error(rng, monkeypatch):
    """Before anything is allocated: the set's size, the free memory and the way out (--device cpu)."""
    from types import SimpleNamespace

    from drive_irl.irl import device as dv

    cycles = [(rng.random((100, K)).astype(np.float32), rng.random(100), np.array([0]), "a") for _ in range(3)]
    small = SimpleNamespace(is_cuda=True, free_memory=10_000, __str__=lambda self: "cuda:0")
    monkeypatch.setattr(dv.wp, "get_device", lambda d: small)
    with pytest.raises(
        InputError, match=r"--device: the training set \(3 cycles, 300 policies.*train with --device cpu"
    ):
        dv.DeviceCycles(cycles, np.ones(K), "cuda:0")


def test_training_on_device_sums_learns_what_numpy_learns(tmp_path, tiny_scenario, monkeypatch):
    """The training loop over irl.device's sums (here on Warp's CPU backend, standing in for a GPU), with a
    re-recording that rebuilds the uploaded set: the weights of the NumPy run up to float32 rounding."""
    from drive_irl.irl import train as tr

    cfg = small_config()
    w = random_weights(5)
    jobs = [(tiny_scenario, None)]
    record(jobs, cfg, w, str(tmp_path / "b.h5"), max_cycles=10)
    b = read_buffer(tmp_path / "b.h5")
    tc = TrainConfig(epochs=6, batch_size=3, seed=2, rerecord_every=3, l2_search=False)
    rerec = rerecorder(jobs, cfg, tmp_path / "rr.h5", max_cycles=10)
    host = train([b], w, tc, rerecord=rerec)
    uploads, real = [], tr.on_device

    def on_cpu(cycles, scales, device, base=None):
        uploads.append((len(cycles), base))
        return real(cycles, scales, "cpu", base)

    monkeypatch.setattr(tr, "on_device", on_cpu)
    dev = train([b], w, tc, rerecord=rerec, device="cuda:0")
    assert [n for n, _ in uploads] == [10, 20], "the training set (no car to validate on), then the grown one"
    assert uploads[0][1] is None and uploads[1][1] is not None, "the grown set extends the first"
    np.testing.assert_allclose(dev.weights.theta, host.weights.theta, rtol=1e-3, atol=1e-6)
    assert dev.chosen_epoch == host.chosen_epoch and dev.rerecords == host.rerecords == 1
