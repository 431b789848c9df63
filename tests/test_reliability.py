"""Whatever a user feeds the readers, they return a valid object or raise the project's own error type."""

import inspect
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drive_irl.config import load_config, load_weights
from drive_irl.errors import DriveIrlError, InputError, ResourceError
from drive_irl.irl.buffer import BufferWriter, read_buffer
from drive_irl.world.odometry import parse_odometry_csv
from drive_irl.world.scenario import SCENARIO_KEYS, read_scenario, scenario_from_dict, scenario_to_dict

from .conftest import DATA, ROOT, run_cli, small_config

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=25,
)
keys = st.sampled_from(
    [
        *SCENARIO_KEYS,
        "centerline",
        "width_m",
        "left",
        "right",
        "points",
        "red",
        "polygon",
        "odometry",
        "t",
        "x",
        "y",
        "yaw",
        "v",
        "speed_limit_mps",
        "cost",
    ]
)
scenario_like = st.recursive(
    st.floats(-100, 100) | st.integers(-3, 3) | st.text(max_size=3) | st.none(),
    lambda c: st.lists(c, max_size=5) | st.dictionaries(keys, c, max_size=6),
    max_leaves=40,
)


def _refused(e: Exception, src) -> None:
    """The readers' contract for bad input: one line, naming the file first."""
    msg = str(e)
    assert "\n" not in msg and msg.startswith(str(src)), msg


def _valid(sc) -> None:
    """The readers' contract for good input: a scenario the reader takes again as it is written."""
    assert sc.lanes and all(np.all(np.isfinite(ln.centerline)) for ln in sc.lanes)
    again = scenario_from_dict(json.loads(json.dumps(scenario_to_dict(sc))), "again.json")
    assert again.id == sc.id and len(again.lanes) == len(sc.lanes) and len(again.vehicles) == len(sc.vehicles)


@FUZZ
@given(json_values)
def test_fuzz_scenario_reader_any_json(data):
    try:
        sc = scenario_from_dict(data, "fuzz.json")
    except InputError as e:
        _refused(e, "fuzz.json")
        return
    _valid(sc)


@FUZZ
@given(st.dictionaries(keys, scenario_like, max_size=7))
def test_fuzz_scenario_reader_scenario_like(data):
    try:
        sc = scenario_from_dict(data, "fuzz.json")
    except InputError as e:
        _refused(e, "fuzz.json")
        return
    _valid(sc)


@FUZZ
@given(st.binary(max_size=300))
def test_fuzz_scenario_file_bytes(tmp_path, raw):
    p = tmp_path / "s.json"
    p.write_bytes(raw)
    try:
        sc = read_scenario(p)
    except InputError as e:
        _refused(e, p)
        return
    _valid(sc)


csv_cells = st.sampled_from(
    ["0", "1", "-1", "0.5", "nan", "inf", "abc", "", "1e400", "t", "x", "y", "yaw", "v", "2", "3"]
)


@FUZZ
@given(st.lists(st.lists(csv_cells, min_size=1, max_size=6), max_size=8), st.booleans())
def test_fuzz_odometry_csv(rows, with_header):
    lines = ([["t", "x", "y", "yaw", "v"]] if with_header else []) + rows
    text = "\n".join(",".join(r) for r in lines)
    try:
        od = parse_odometry_csv(text, "fuzz.csv")
    except InputError as e:
        _refused(e, "fuzz.csv")
        return
    assert np.all(np.diff(od.t) > 0) and np.all(np.isfinite(od.x)) and len(od) >= 2


toml_lines = st.sampled_from(
    [
        "[planner]",
        "[vehicle]",
        "[features]",
        "[weights]",
        "[normalization]",
        "budget = 5",
        "budget = -1",
        "budget = 'x'",
        "transition_s = nan",
        "curb = 1.0",
        "lane_center = inf",
        "speed = 2",
        "discount = 0.5",
        "x = [1, 2]",
        "= 3",
        "[[a]]",
        "wheelbase_m = 3.0",
        "velocity_deviation = 1",
    ]
)


@FUZZ
@given(st.lists(toml_lines, max_size=10))
def test_fuzz_toml_readers(tmp_path, lines):
    p = tmp_path / "c.toml"
    p.write_text("\n".join(lines) + "\n")
    for reader in (load_config, load_weights):
        try:
            got = reader(p)
        except DriveIrlError as e:
            _refused(e, p)
            continue
        if reader is load_config:  # every value finite, as the planner takes it
            json.dumps(got.to_dict(), allow_nan=False)
        else:
            assert all(math.isfinite(x) and x >= 0 for x in got.theta)


@FUZZ
@given(st.binary(min_size=0, max_size=600))
def test_fuzz_buffer_reader_bytes(tmp_path, raw):
    p = tmp_path / "b.h5"
    p.write_bytes(b"\x89HDF\r\n\x1a\n" + raw if raw[:1] == b"\x00" else raw)
    with pytest.raises(InputError):
        read_buffer(p)


def test_truncated_and_foreign_hdf5(tmp_path):
    good = tmp_path / "g.h5"
    with BufferWriter(good, {"recording_weights": "[]", "config": "{}"}) as w:
        w.source_index("s", "d")
    raw = good.read_bytes()
    (tmp_path / "t.h5").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(InputError):
        read_buffer(tmp_path / "t.h5")
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = np.arange(3)
    with pytest.raises(InputError, match="not a drive-irl replay buffer"):
        read_buffer(tmp_path / "other.h5")
    with h5py.File(tmp_path / "b.h5", "w") as f:  # right schema, missing datasets
        f.attrs.update(
            {
                "schema": "drive-irl-replay-buffer",
                "schema_version": 4,
                "feature_names": json.dumps(json.loads(h5py.File(good, "r").attrs["feature_names"])),
            }
        )
    with pytest.raises(InputError, match="damaged or incomplete"):
        read_buffer(tmp_path / "b.h5")


def test_second_writer_is_refused(tmp_path):
    p = tmp_path / "b.h5"
    with BufferWriter(p, {"recording_weights": "[]", "config": "{}"}):
        code = "\n".join(
            [
                f"import sys; sys.path.insert(0, {str(ROOT)!r})",
                "from drive_irl.irl.buffer import BufferWriter",
                "from drive_irl.errors import InputError",
                "try:",
                f"    BufferWriter({str(p)!r}, {{'recording_weights': '[]', 'config': '{{}}'}}, resume=True)",
                "except InputError as e:",
                "    print(e); sys.exit(3)",
            ]
        )
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 3, r.stderr
    assert "another process" in r.stdout
    assert read_buffer(p).n_cycles == 0


def test_configuration_too_large_for_the_device_is_refused_before_allocating():
    from drive_irl.planner_warp.planner import Planner, estimate_bytes
    from drive_irl.world.maps import rasterize
    from drive_irl.world.scenario import Lane, Scenario

    c = np.stack([np.linspace(0, 50, 11), np.zeros(11)], axis=1)
    fmap = rasterize(Scenario("s", (Lane("a", c, np.full(11, 3.5), 10.0),)))
    cfg = small_config(budget=65536, actions_lon=8, actions_lat=8)
    need = estimate_bytes(cfg, fmap.data.shape[0] * fmap.data.shape[1])
    with pytest.raises(ResourceError, match="MiB of device memory"):
        Planner(cfg, fmap, (), "cpu", memory_limit_bytes=need // 2)


def _default_sigint() -> None:
    """In the child before it starts Python: Ctrl-C as at a terminal. A shell without job control starts
    background jobs with SIGINT ignored, and Python installs no KeyboardInterrupt handler where it finds it so."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _cli(args, env):
    return subprocess.Popen(
        [sys.executable, "-m", "drive_irl.cli.main", *map(str, args)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
    )


def test_sigint_during_record_and_train_keeps_whole_files(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    sc = tmp_path / "s.json"
    cfgp = tmp_path / "p.toml"
    cfgp.write_text("[planner]\nbudget = 256\nactions_lon = 4\nactions_lat = 4\n")
    subprocess.run(
        [sys.executable, "-m", "drive_irl.cli.main", "scenario", "make", "straight", "--length", "1500", "--out", sc],
        check=True,
        env=env,
        capture_output=True,
    )
    buf = tmp_path / "b.h5"
    p = _cli(["record", "--scenario", sc, "--config", cfgp, "--out", buf], env)
    deadline = time.time() + 120
    while time.time() < deadline and p.poll() is None:  # until the first cycles are committed
        # the committed counter alone: reading the whole growing buffer takes longer and longer on a loaded
        # machine, and fails whenever it overlaps a flush, so the recording could end before one read succeeds
        try:
            with h5py.File(buf, "r", locking=False) as f:
                if int(f.attrs["n_cycles"]) >= 1:
                    break
        except (OSError, KeyError):  # not there yet, or caught in the middle of a flush
            pass
        time.sleep(0.1)
    assert p.poll() is None, "the recording ended before it could be interrupted"
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "--resume" in err and "Traceback" not in err
    n = read_buffer(buf).n_cycles
    assert n >= 1
    out = tmp_path / "t"
    never = tmp_path / "train.toml"  # a buffer of a cycle or two converges within a second: train on regardless
    never.write_text("[train]\ngrad_tol = 0\n")
    p = _cli(["train", buf, "--epochs", "100000", "--patience", "0", "--train-config", never, "--out", out], env)
    while not (out / "weights.toml").exists():
        time.sleep(0.05)
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "Traceback" not in err, (p.returncode, err[-2000:])
    w = load_weights(out / "weights.toml")  # whole: the file is replaced atomically every epoch
    assert w.scales is not None
    hist = (out / "history.csv").read_text().splitlines()
    assert hist[0].startswith("epoch,") and len(hist) >= 2


def test_sigkill_during_train_then_resume(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    from drive_irl.config import random_weights
    from drive_irl.irl.record import record
    from drive_irl.world.generators import make

    record(
        [(make("straight", 4, length_m=250.0), None)],
        small_config(),
        random_weights(1),
        str(tmp_path / "b.h5"),
        max_cycles=12,
    )
    out = tmp_path / "t"
    never = tmp_path / "train.toml"  # no convergence before the kill, nor before the resumed epochs
    never.write_text("[train]\ngrad_tol = 0\n")
    p = _cli(
        ["train", tmp_path / "b.h5", "--epochs", "100000", "--patience", "0", "--train-config", never, "--out", out],
        env,
    )
    while not (out / "checkpoint.npz").exists():
        time.sleep(0.05)
    time.sleep(1.0)
    p.send_signal(signal.SIGKILL)
    p.wait()
    w = load_weights(out / "weights.toml")
    assert w.scales is not None
    done = len((out / "history.csv").read_text().splitlines()) - 2
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "drive_irl.cli.main",
            "train",
            tmp_path / "b.h5",
            "--epochs",
            str(done + 3),
            "--patience",
            "0",
            "--train-config",
            never,
            "--resume",
            "--out",
            out,
        ],
        env=env,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert len((out / "history.csv").read_text().splitlines()) - 2 == done + 3


@FUZZ
@given(st.one_of(st.binary(max_size=200), st.text(max_size=200).map(lambda t: f"<commonRoad>{t}</commonRoad>")))
def test_fuzz_commonroad_reader(tmp_path, raw):
    from drive_irl.world.commonroad_import import import_commonroad

    p = tmp_path / "x.xml"
    p.write_bytes(raw if isinstance(raw, bytes) else raw.encode())
    try:
        sc = import_commonroad(p)
    except InputError as e:
        _refused(e, p)
        return
    _valid(sc)


def test_sigint_during_the_demo_exits_130_without_a_summary(tmp_path):
    """Ctrl-C while the demo trains (inside `train`, which keeps its own files whole): the demo stops with exit
    status 130 and one line, and writes no summary.json or report.md that would look complete."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = tmp_path / "d"
    p = _cli(["demo", "--out", out], env)
    deadline = time.time() + 300
    while not (out / "straight" / "irl_random_7" / "history.csv").exists() and time.time() < deadline:
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err.strip().splitlines()[-1]
    assert not (out / "summary.json").exists() and not (out / "report.md").exists()


def _cycle(rng, n, source, t):
    from drive_irl.irl.buffer import CycleRecord
    from drive_irl.layout import K

    f32 = np.float32
    feats, dist, val = rng.normal(size=(n, K)).astype(f32), rng.random(n).astype(f32), rng.random(n).astype(f32)
    demos = np.arange(min(n, 3), dtype=np.int32)
    return CycleRecord(feats, dist, val, demos, 0, np.full(6, t), t, source, 0.1)


def _chunks(f):
    """Per dataset of an open (flushed) file: (byte offset, size, bytes) of every stored chunk."""
    out, names = {}, []
    raw = open(f.filename, "rb").read()
    f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
    for name in names:
        ds = f[name]
        infos = [ds.id.get_chunk_info(i) for i in range(ds.id.get_num_chunks())]
        out[name] = [(i.byte_offset, i.size, raw[i.byte_offset : i.byte_offset + i.size]) for i in infos]
    return out


@pytest.mark.parametrize("chunk", [None, 300])
def test_committed_chunks_are_never_written_again(tmp_path, chunk):
    """A chunk holding committed rows is never rewritten or moved by later groups of cycles: a kill at any moment
    cannot damage what was committed (HDF5 moves a rewritten compressed chunk and reuses the space it frees). A
    resumed recording never writes into the old file at all: it copies the committed cycles into a new one that
    replaces it (the old file, killed or not, is never opened for writing)."""
    p, attrs = tmp_path / "b.h5", {"recording_weights": "[]", "config": "{}"}
    rng = np.random.default_rng(3)
    sent, seen = [], []
    for run in range(2):
        seen = []  # each run's own file
        inode = p.stat().st_ino if run > 0 else None
        kw = {} if chunk is None else {"chunk_policies": chunk}
        with BufferWriter(p, attrs, resume=run > 0, flush_s=1e9, **kw) as w:
            src = w.source_index("s", "d")
            for _group in range(6):
                for _ in range(int(rng.integers(1, 4))):
                    sent.append(_cycle(rng, int(rng.integers(0, 700)), src, float(len(sent))))
                    w.append(sent[-1])
                w.flush()
                now = _chunks(w.f)
                for before in seen:  # every chunk stored after an earlier commit is still there, byte for byte
                    for name, chunks in before.items():
                        assert set(chunks) <= set(now[name]), f"{name}: a committed chunk was written again"
                seen.append(now)
            if run > 0:
                assert p.stat().st_ino != inode, "a resumed recording writes a new file"
    b = read_buffer(p)
    assert b.n_cycles == len(sent) and len(b.value) == sum(len(r.value) for r in sent)
    for c, r in enumerate(sent):
        sl = slice(int(b.offset[c]), int(b.offset[c] + b.count[c]))
        np.testing.assert_array_equal(b.features[sl], r.features)
        np.testing.assert_array_equal(b.value[sl], r.value)
        dem = b.demo_index[b.demo_offset[c] : b.demo_offset[c] + b.demo_count[c]]
        np.testing.assert_array_equal(dem, r.demo_index)
        assert b.t[c] == r.t
    with h5py.File(p, "r") as f:
        assert f.attrs["n_cycles"] == len(sent)
        assert f["policies/features"].chunks[0] == (chunk or 1024)


def test_policy_sets_read_as_one_batch_are_written_straight_from_it_as_separate_arrays_are(tmp_path):
    """Cycles whose policy sets are consecutive rows of one array (a batch as the planner reads it) are written
    from that array without a copy (whole chunks, then the padded rest) and read back as the same cycles written
    from arrays of their own; a gap or another array among them takes the copying path."""
    from drive_irl.irl.buffer import CHUNK_POLICIES, CycleRecord, _rows_of_one_array
    from drive_irl.layout import K

    rng = np.random.default_rng(5)
    counts = [CHUNK_POLICIES, 700, CHUNK_POLICIES + 300, 5]
    n = sum(counts)
    feats = rng.normal(size=(n + 9, K)).astype(np.float32)
    dist, val = (rng.uniform(0, 5, n + 9).astype(np.float32) for _ in range(2))
    at = np.concatenate([[0], np.cumsum(counts)])
    views = [slice(int(a), int(b)) for a, b in zip(at[:-1], at[1:], strict=True)]
    assert _rows_of_one_array([feats[v] for v in views], feats.dtype) is not None
    assert _rows_of_one_array([feats[v] for v in (views[0], views[2])], feats.dtype) is None  # a gap
    assert _rows_of_one_array([feats[views[0]], feats[views[1]].copy()], feats.dtype) is None
    assert _rows_of_one_array([dist[views[0]]], np.float64) is None
    gap = [slice(v.start + (c == 3) * 9, v.stop + (c == 3) * 9) for c, v in enumerate(views)]  # the last apart
    attrs = {"recording_weights": "[]", "config": "{}"}
    got = {}
    for name, rows, own in (("views", views, False), ("copies", views, True), ("gap", gap, False)):
        with BufferWriter(tmp_path / f"{name}.h5", attrs, flush_s=1e9) as w:
            src = w.source_index("s", "d")
            for c, v in enumerate(rows):
                arrays = [a[v].copy() if own else a[v] for a in (feats, dist, val)]
                w.append(CycleRecord(*arrays, np.arange(c, dtype=np.int32), 0, np.full(6, c), float(c), src, 0.1))
        got[name] = read_buffer(tmp_path / f"{name}.h5")
    for k in ("features", "distance", "value", "offset", "count", "demo_index"):
        np.testing.assert_array_equal(getattr(got["views"], k), getattr(got["copies"], k), err_msg=k)
    for name, rows in (("copies", views), ("gap", gap)):
        b = got[name]
        for c, v in enumerate(rows):
            sl = slice(int(b.offset[c]), int(b.offset[c] + b.count[c]))
            for k, a in (("features", feats), ("distance", dist), ("value", val)):
                np.testing.assert_array_equal(getattr(b, k)[sl], a[v], err_msg=f"{name} {k} {c}")


def test_a_recording_chunks_its_policy_rows_by_its_planners_budget(tmp_path):
    """One full cycle a chunk, 1,024 to 4,096 rows; a recording at the small test budget gets 1,024."""
    from drive_irl.config import configs_dir
    from drive_irl.irl.buffer import policy_chunk
    from drive_irl.irl.record import record
    from drive_irl.world.generators import make

    assert [policy_chunk(n) for n in (64, 1024, 2500, 4096, 65536)] == [1024, 1024, 2500, 4096, 4096]
    cfg = small_config(horizon_steps=2)
    weights = load_weights(configs_dir() / "weights" / "expert.toml")
    record([(make("straight", 1, length_m=150.0), None)], cfg, weights, str(tmp_path / "b.h5"), max_cycles=2)
    with h5py.File(tmp_path / "b.h5", "r") as f:
        assert f["policies/features"].chunks[0] == policy_chunk(cfg.planner.budget)


def test_buffers_of_older_schemas_are_refused_in_one_line(tmp_path):
    """A buffer of schema 3 (19 features, no padded chunks) is refused by read and resume, saying why."""
    from drive_irl.irl.buffer import SCHEMA

    p = tmp_path / "v3.h5"
    with h5py.File(p, "w") as f:
        f.attrs.update({"schema": SCHEMA, "schema_version": 3, "n_cycles": 0, "n_policies": 0, "n_demos": 0})
    with pytest.raises(InputError, match="schema version 3 holds 19 features and no padded chunks"):
        read_buffer(p)
    with pytest.raises(InputError, match="schema version 3 holds 19 features"):
        BufferWriter(p, {"recording_weights": "[]", "config": "{}"}, resume=True)


def test_repeated_kills_of_a_recording_lose_no_committed_cycle(tmp_path):
    """A writer appending as fast as it can is killed at random moments, 12 times over: the buffer is read every
    time, and never holds fewer cycles than the writer had reported committed."""
    code = "\n".join(
        [
            f"import sys; sys.path.insert(0, {str(ROOT)!r})",  # the writer alone: no test module, no Warp
            "import numpy as np",
            "from drive_irl.irl.buffer import BufferWriter",
            *inspect.getsource(_cycle).splitlines(),
            "rng = np.random.default_rng(int(sys.argv[2]))",
            "with BufferWriter(sys.argv[1], {'recording_weights': '[]', 'config': '{}'}, resume=True) as w:",
            "    src, i = w.source_index('s', 'd'), w.cycles_of(0)",
            "    while True:",
            "        w.append(_cycle(rng, int(rng.integers(50, 400)), src, float(i)))",
            "        i += 1",
            "        if i % 4 == 0:",
            "            w.flush(); print(i, flush=True)",
        ]
    )
    p = tmp_path / "b.h5"
    rng = np.random.default_rng(0)
    committed = 0
    for k in range(12):
        proc = subprocess.Popen([sys.executable, "-c", code, str(p), str(k)], stdout=subprocess.PIPE, text=True)
        for _ in range(int(rng.integers(1, 6))):  # a few commits, then a kill at a random moment
            line = proc.stdout.readline()
            assert line, "the writer stopped by itself"
            committed = int(line)
        time.sleep(float(rng.uniform(0.0, 0.05)))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
        b = read_buffer(p)
        assert b.n_cycles >= committed
        np.testing.assert_array_equal(b.t, np.arange(b.n_cycles))  # whole, in order, no cycle twice
        committed = b.n_cycles


def test_flipped_bytes_in_a_buffer_are_detected_or_harmless(tmp_path):
    """Every dataset carries a checksum per chunk: flipping bytes anywhere in a buffer either leaves what is read
    unchanged or gives a one-line InputError; never different data read silently. Each read runs in a forked
    child: libhdf5 itself can crash on some damaged metadata (a crash reads nothing silently, but it is counted
    and must stay rare)."""
    from drive_irl.config import random_weights
    from drive_irl.irl.buffer import read_buffer
    from drive_irl.irl.record import record
    from drive_irl.world.generators import make

    src = tmp_path / "b.h5"
    record([(make("straight", 4, length_m=250.0), None)], small_config(), random_weights(1), str(src), max_cycles=6)
    good = read_buffer(src)
    raw = src.read_bytes()
    rng = np.random.default_rng(5)
    names = ("features", "distance", "value", "offset", "count", "demo_index", "start_state", "t")
    outcome = {"detected": 0, "same": 0, "differs": 0, "crashed": 0}
    for trial, pos in enumerate(rng.integers(0, len(raw), 120)):
        bad = bytearray(raw)
        for k in range(3):  # a few neighbouring bytes
            if pos + k < len(bad):
                bad[pos + k] ^= 0xFF
        path = tmp_path / f"c{trial}.h5"
        path.write_bytes(bytes(bad))
        child = os.fork()
        if child == 0:  # the child reads and exits with 0 (same), 1 (InputError) or 2 (different data)
            code = 2
            try:
                b = read_buffer(path)
                code = 0 if all(np.array_equal(getattr(b, n), getattr(good, n)) for n in names) else 2
            except InputError:
                code = 1
            finally:
                os._exit(code)
        _, status = os.waitpid(child, 0)
        if os.WIFSIGNALED(status):
            outcome["crashed"] += 1
        else:
            outcome[("same", "detected", "differs")[os.WEXITSTATUS(status)]] += 1
    assert outcome["differs"] == 0 and outcome["detected"] > 20 and outcome["crashed"] <= 3, outcome


def test_two_recordings_started_at_once_on_one_new_file(tmp_path):
    """Of two `record` runs started together on the same new file exactly one writes it; the other stops with a
    one-line error; the file holds one whole run."""
    from drive_irl.irl.buffer import read_buffer
    from drive_irl.world.generators import make
    from drive_irl.world.scenario import write_scenario

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    sc = tmp_path / "s.json"
    write_scenario(make("straight", 4, length_m=250.0), sc)
    cfg = tmp_path / "p.toml"
    cfg.write_text("[planner]\nbudget = 32\nactions_lon = 2\nactions_lat = 2\nhorizon_steps = 2\n")
    for trial in range(2):
        out = tmp_path / f"b{trial}.h5"
        args = ["record", "--scenario", sc, "--config", cfg, "--out", out, "--max-cycles", "5"]
        procs = [_cli(args, env) for _ in range(2)]
        results = [(p.wait(timeout=300), p.communicate()[1]) for p in procs]
        codes = sorted(r[0] for r in results)
        assert codes == [0, 1], results
        err = next(e for c, e in results if c == 1)
        assert "Traceback" not in err and err.strip().startswith("error:") and len(err.strip().splitlines()) == 1
        assert read_buffer(out).n_cycles == 5
        assert not list(tmp_path.glob(f".b{trial}.h5.*.tmp"))


WRONG_VALUES = ['"text"', "[1, 2]", "{a = 1}", "true", "nan", "inf", "-inf", "1e400", "-1e30", "1e30"]


def _toml_keys():
    import dataclasses

    from drive_irl.config import DriverStyle, FeatureConfig, PlannerConfig, TrainConfig, VehicleConfig

    out = []
    for section, cls in (("planner", PlannerConfig), ("vehicle", VehicleConfig), ("features", FeatureConfig)):
        out += [("planner", section, f.name, f.default) for f in dataclasses.fields(cls)]
    out += [("train", "train", f.name, f.default) for f in dataclasses.fields(TrainConfig)]
    out += [("driver", "driver", f.name, f.default) for f in dataclasses.fields(DriverStyle)]
    return out


@FUZZ
@given(st.sampled_from(_toml_keys()), st.sampled_from(WRONG_VALUES))
def test_every_config_key_refuses_wrong_values_naming_the_key(tmp_path, key, value):
    """Each key of every configuration table, given a value of the wrong type or out of its range, is refused
    with an error naming the file and the key; a value that fits the key's type and range is accepted."""
    from drive_irl.config import ConfigError, load_config, load_driver_style, load_train_config

    kind, section, name, default = key
    p = tmp_path / "c.toml"
    p.write_text(f"[{section}]\n{name} = {value}\n")
    load = {"planner": load_config, "train": load_train_config, "driver": load_driver_style}[kind]
    try:
        cfg = load(p)
    except ConfigError as e:
        assert str(p) in str(e) and name in str(e), str(e)
        return
    # accepted: the value must be a finite number of the key's type (e.g. a large number for an unbounded key)
    got = getattr(getattr(cfg, section) if kind == "planner" else cfg, name)
    assert type(got) is type(default) and (not isinstance(got, float) or np.isfinite(got)), (name, value, got)


@FUZZ
@given(st.sampled_from(range(12)), st.sampled_from([*WRONG_VALUES, "-1.0", "2e6"]))
def test_every_weight_refuses_wrong_values_naming_the_feature(tmp_path, i, value):
    from drive_irl.config import ConfigError, load_weights, random_weights
    from drive_irl.layout import FEATURE_NAMES

    name = FEATURE_NAMES[i]
    lines = random_weights(0).to_toml().splitlines()
    p = tmp_path / "w.toml"
    p.write_text("\n".join(f"{name} = {value}" if ln.startswith(f"{name} =") else ln for ln in lines) + "\n")
    with pytest.raises(ConfigError, match=name):
        load_weights(p)


def _scenario_leaves(d, path=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _scenario_leaves(v, (*path, k))
    elif isinstance(d, list) and d and isinstance(d[0], dict | list):
        for i, v in enumerate(d[:2]):
            yield from _scenario_leaves(v, (*path, i))
    yield path


SCENARIO = None


def _scenario_dict():
    global SCENARIO
    if SCENARIO is None:
        from drive_irl.world.generators import make
        from drive_irl.world.scenario import scenario_to_dict

        SCENARIO = scenario_to_dict(make("urban", 1, length_m=120.0))
    return SCENARIO


@FUZZ
@given(st.data(), st.sampled_from(["text", [1, "a"], {"x": 1}, True, None, -1.0, 1e300, [], [[1.0]]]))
def test_every_scenario_key_refuses_wrong_values(data, value):
    """Any key of a valid scenario (lanes, edges, stop lines, crosswalks, demonstrations and their odometry)
    replaced by a value of another type: a valid scenario or one InputError, never another exception."""
    import copy

    from drive_irl.world.scenario import scenario_from_dict

    base = _scenario_dict()
    paths = [p for p in _scenario_leaves(base) if p]
    path = data.draw(st.sampled_from(paths))
    d = copy.deepcopy(base)
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    try:
        sc = scenario_from_dict(d)
    except InputError:
        return
    assert sc.lanes


def _small(tmp_path) -> Path:
    """A planner TOML of 32 states x 8 actions, 4 steps: the size these tests plan at."""
    cfg = tmp_path / "p.toml"
    cfg.write_text("[planner]\nbudget = 32\nactions_lon = 4\nactions_lat = 2\nhorizon_steps = 4\n")
    return cfg


def _full_after(monkeypatch, n: int):
    """The free space os.statvfs reports: as it is for the first ``n`` calls, then 40 KiB. Returns the real one."""
    real, calls = os.statvfs, {"n": 0}

    class Full:
        f_frsize, f_bavail = 4096, 10

    def statvfs(path):
        calls["n"] += 1
        return real(path) if calls["n"] <= n else Full()

    monkeypatch.setattr(os, "statvfs", statvfs)
    return real


def _cut_short(monkeypatch, module):
    """drive_closed_loop in ``module`` as Ctrl-C leaves it: a few cycles, then marked interrupted."""
    real = module.drive_closed_loop

    def cut(*args, **kw):
        res = real(*args, **{**kw, "cycles": 2})
        res.interrupted, res.stopped = True, "interrupted"
        return res

    monkeypatch.setattr(module, "drive_closed_loop", cut)


def test_ctrl_c_while_experiment_planted_drives_its_demonstrations_stops_the_run(tmp_path, monkeypatch, capsys):
    """A Ctrl-C while the planted experiment drives its own demonstrations stops the experiment (exit 130, one
    line, no summary), not just that drive."""
    import drive_irl.planner_warp.mpc as mpc

    _cut_short(monkeypatch, mpc)
    cfg = _small(tmp_path)
    out = tmp_path / "planted"
    code, _, err = run_cli(["experiment", "planted", "--quick", "--config", cfg, "--out", out], capsys)
    assert code == 130 and "interrupted" in err.strip().splitlines()[-1] and "Traceback" not in err, err
    assert not (out / "summary.json").exists()


def test_ctrl_c_inside_a_closed_loop_drive_is_not_scored_as_a_short_drive(tmp_path, monkeypatch, capsys):
    import drive_irl.irl.closed_loop as cl

    f = tmp_path / "s.json"
    run_cli(["scenario", "make", "straight", "--length", "150", "--out", f], capsys)
    _cut_short(monkeypatch, cl)
    cfg = _small(tmp_path)
    args = [
        "evaluate",
        "--closed-loop",
        "--scenario",
        f,
        "--config",
        cfg,
        "--weights",
        "expert",
        "--out",
        tmp_path / "c",
    ]
    code, _, err = run_cli(args, capsys)
    assert code == 130 and "interrupted" in err and "Traceback" not in err, err
    assert (
        not (tmp_path / "c" / "per_drive.csv").exists()
        or "interrupted" in (tmp_path / "c" / "summary.json").read_text()
    )


def test_a_second_command_writing_into_a_locked_out_folder_stops_at_once(tmp_path, capsys):
    """While one command writes into an output folder (here: a lock held as plan holds it), a second plan or
    evaluate into it stops with one line and writes nothing; once the lock is gone the folder is usable again."""
    import fcntl

    f = tmp_path / "s.json"
    run_cli(["scenario", "make", "straight", "--length", "150", "--out", f], capsys)
    cfg = _small(tmp_path)
    out = tmp_path / "run"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    try:
        for args in (["plan", "--scenario", f, "--config", cfg, "--cycles", "2", "--out", out],
                     ["evaluate", "--scenario", f, "--config", cfg, "--weights", "expert", "--out", out]):  # fmt: skip
            code, _, err = run_cli(args, capsys)
            assert code == 1 and "another drive-irl command is writing into this folder" in err, (args, err)
            assert len(err.strip().splitlines()) == 1 and not any(out.iterdir())
    finally:
        os.close(fd)
    code, _, err = run_cli(["plan", "--scenario", f, "--config", cfg, "--cycles", "2", "--out", out], capsys)
    assert code == 0 and (out / "metrics.json").is_file(), err


def test_a_full_disk_is_one_line_and_leaves_no_partial_file(tmp_path, monkeypatch, capsys):
    """A write that runs out of space (ENOSPC injected into every text write after its first bytes): one line
    naming the file, exit 1, no traceback, and neither the output nor its temporary file left behind."""
    import errno
    from pathlib import Path

    def full(self, data, *a, **k):
        with open(self, "w") as fh:
            fh.write(data[:10])
        raise OSError(errno.ENOSPC, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_text", full)
    for args, name in ((["scenario", "make", "straight", "--length", "150", "--out", tmp_path / "s.json"], "s.json"),
                       (["weights", "random", "--seed", "3", "--out", tmp_path / "r.toml"], "r.toml")):  # fmt: skip
        code, out, err = run_cli(args, capsys)
        assert code == 1 and "Traceback" not in err + out, err
        assert err.strip().splitlines() == [f"error: {tmp_path / name}: No space left on device"], err
        assert sorted(p.name for p in tmp_path.iterdir()) == [], list(tmp_path.iterdir())


def test_numbers_of_any_size_are_one_line_naming_the_key(tmp_path, capsys):
    """Integers too large for a float (400 and 5,000 digits, past Python's own limit), coordinates of 1e300 in a
    lane, an odometry and a vehicle track, a manifest whose tables are strings or whose source is empty: one line
    naming the file and the key, exit 1, no traceback."""
    f, h = tmp_path / "s.json", tmp_path / "h.json"
    run_cli(["scenario", "make", "straight", "--length", "150", "--out", f], capsys)
    run_cli(["scenario", "make", "highway", "--length", "200", "--out", h], capsys)
    s, hv = json.loads(f.read_text()), json.loads(h.read_text())
    cases = []
    for digits in (400, 5000):  # written as text: json.dumps itself refuses 5,000 digits
        p = tmp_path / f"int{digits}.json"
        was = f'"speed_limit_mps": {json.dumps(s["lanes"][0]["speed_limit_mps"])}'
        p.write_text(json.dumps(s).replace(was, '"speed_limit_mps": ' + "9" * digits, 1))
        cases.append((p, "lanes[0].speed_limit_mps"))
    for name, edit, key in (
        ("lane", lambda d: d["lanes"][0]["centerline"][0].__setitem__(0, 1e300), "lanes[0].centerline"),
        ("odo", lambda d: d["demonstrations"][0]["odometry"]["x"].__setitem__(3, 1e300), "odometry: x"),
    ):
        d = json.loads(json.dumps(s))
        edit(d)
        (tmp_path / f"{name}.json").write_text(json.dumps(d))
        cases.append((tmp_path / f"{name}.json", key))
    hv["vehicles"][0]["track"]["x"][2] = 1e300
    (tmp_path / "veh.json").write_text(json.dumps(hv))
    cases.append((tmp_path / "veh.json", "track: x"))
    cfg = _small(tmp_path)
    for p, key in cases:
        args = ["plan", "--scenario", p, "--config", cfg, "--cycles", "1", "--out", tmp_path / "o"]
        code, out, err = run_cli(args, capsys)
        lines = err.strip().splitlines()
        assert code == 1 and len(lines) == 1 and "Traceback" not in err + out, (p.name, err)
        assert lines[0].startswith(f"error: {p}") and key in lines[0], (p.name, lines)
    empty = '[dataset]\nsource = ""\n[locations.a]\ntrain = ["x"]\ntest = ["y"]\n'
    for text, needle in (('dataset = "x"\n', "dataset must be a table"), (empty, "source is missing or empty")):
        m = tmp_path / "m.toml"
        m.write_text(text)
        code, _, err = run_cli(["experiment", "dataset", "--dataset", m, "--out", tmp_path / "e"], capsys)
        assert code == 1 and needle in err and len(err.strip().splitlines()) == 1, err


def _damage(src, dst, how):
    import shutil

    import h5py

    shutil.copy(src, dst)
    with h5py.File(dst, "a") as f:
        how(f)
    return dst


def _replace(f, name, data):
    del f[name]
    f.create_dataset(name, data=data, maxshape=(None, *np.shape(data)[1:]))


def test_hand_damaged_buffers_are_one_line_naming_the_dataset_or_attribute(tmp_path, capsys):
    """A buffer rewritten by hand with h5py (features of 12 columns, 1-D or strings, float offsets, a start state
    of 5 columns, config not JSON, a planner of 0 horizon steps, sources an object, recording weights not JSON or
    NaN, stride 0) and a fleet manifest whose shards are missing, not JSON or an object: train refuses each with
    one line naming what is wrong, exit 1, no traceback."""
    import h5py

    f = tmp_path / "s.json"
    run_cli(["scenario", "make", "straight", "--length", "150", "--out", f], capsys)
    cfg = _small(tmp_path)
    good = tmp_path / "good.h5"
    code, _, err = run_cli(["record", "--scenario", f, "--config", cfg, "--max-cycles", "3", "--out", good], capsys)
    assert code == 0, err
    with h5py.File(good, "r") as g:
        P, C = g["policies/features"].shape[0], g["cycles/offset"].shape[0]
        conf = json.loads(g.attrs["config"])
    zero = json.dumps({**conf, "planner": {**conf["planner"], "horizon_steps": 0}})
    cases = {
        "features12": (lambda h: _replace(h, "policies/features", np.zeros((P, 12), np.float32)), "policies/features"),
        "features1d": (lambda h: _replace(h, "policies/features", np.zeros(P, np.float32)), "policies/features"),
        "features_str": (lambda h: _replace(h, "policies/features", np.array(["x"] * P, "S2")), "policies/features"),
        "offset_float": (lambda h: _replace(h, "cycles/offset", np.zeros(C, np.float64)), "cycles/offset"),
        "start5": (lambda h: _replace(h, "cycles/start_state", np.zeros((C, 5))), "cycles/start_state"),
        "config_brace": (lambda h: h.attrs.__setitem__("config", "{"), "attribute config"),
        "config_zero": (lambda h: h.attrs.__setitem__("config", zero), "horizon_steps"),
        "sources_obj": (lambda h: h.attrs.__setitem__("sources", '{"a": 1}'), "attribute sources"),
        "weights_text": (lambda h: h.attrs.__setitem__("recording_weights", "fast"), "attribute recording_weights"),
        "weights_nan": (lambda h: h.attrs.__setitem__("recording_weights", "[NaN]"), "attribute recording_weights"),
        "stride0": (lambda h: h.attrs.__setitem__("stride", 0), "attribute stride"),
    }  # fmt: skip
    man = {"schema": "drive-irl-replay-buffer-manifest", "schema_version": 1}
    for name, shards, needle in (("no_shards", None, "attribute shards is missing"),
                                 ("shards_text", "{", "attribute shards is not JSON"),
                                 ("shards_obj", '{"a": 1}', "attribute shards is not a JSON list")):  # fmt: skip
        with h5py.File(tmp_path / f"{name}.h5", "w") as h:
            for k, v in {**man, **({"shards": shards} if shards is not None else {})}.items():
                h.attrs[k] = v
        cases[name] = (None, needle)
    for name, (how, needle) in cases.items():
        p = tmp_path / f"{name}.h5"
        if how is not None:
            _damage(good, p, how)
        code, out, err = run_cli(["train", p, "--epochs", "1", "--out", tmp_path / f"t_{name}"], capsys)
        lines = err.strip().splitlines()
        assert code == 1 and len(lines) == 1 and "Traceback" not in err + out, (name, err)
        assert str(p) in lines[0] and needle in lines[0], (name, lines[0])


def test_a_truncated_buffer_is_called_truncated_not_locked(tmp_path, capsys):
    """A buffer cut at 10 to 90 % of its bytes: 'truncated (N of M bytes)', never 'open in another process'."""
    f = tmp_path / "s.json"
    run_cli(["scenario", "make", "straight", "--length", "150", "--out", f], capsys)
    cfg = _small(tmp_path)
    good = tmp_path / "good.h5"
    assert run_cli(["record", "--scenario", f, "--config", cfg, "--max-cycles", "3", "--out", good], capsys)[0] == 0
    data = good.read_bytes()
    for frac in (0.1, 0.5, 0.9):
        p = tmp_path / f"cut{frac}.h5"
        p.write_bytes(data[: int(len(data) * frac)])
        code, _, err = run_cli(["train", p, "--out", tmp_path / f"t{frac}"], capsys)
        assert code == 1 and "the file is truncated" in err and "another process" not in err, err


def test_sizes_are_checked_before_a_file_is_read(tmp_path, capsys, monkeypatch):
    """An odometry CSV or a scenario that is /dev/zero, and an archive member larger than the limit: one line,
    exit 1, before any byte is read whole (the limits: drive_irl.numbers.FILE_MAX_BYTES)."""
    import tarfile

    from drive_irl import numbers

    f = tmp_path / "s.json"
    run_cli(["scenario", "make", "straight", "--length", "150", "--out", f], capsys)
    s = json.loads(f.read_text())
    s["demonstrations"][0].pop("odometry")
    s["demonstrations"][0]["odometry_csv"] = "/dev/zero"
    (tmp_path / "zero.json").write_text(json.dumps(s))
    for sc, kind in ((tmp_path / "zero.json", "odometry"), (Path("/dev/zero"), "scenario")):
        needle = f"/dev/zero: not a regular file; {kind} files are read whole"
        code, _, err = run_cli(["plan", "--scenario", sc, "--cycles", "1", "--out", tmp_path / "o"], capsys)
        assert code == 1 and needle in err and len(err.strip().splitlines()) == 1, err
    xml = DATA / "USA_US101-4_1_T-1.xml"
    with tarfile.open(tmp_path / "a.tar.xz", "w:xz") as tf:
        tf.add(xml, arcname=xml.name)
    args = [
        "import",
        "manifest",
        tmp_path / "a.tar.xz",
        "--train",
        "USA*",
        "--test",
        "USA*",
        "--out",
        tmp_path / "m.toml",
    ]
    monkeypatch.setitem(numbers.FILE_MAX_BYTES, "archive member", 1000)
    code, _, err = run_cli(args, capsys)
    assert code == 1 and "larger than any CommonRoad file read" in err and not (tmp_path / "m.toml").exists(), err


def test_a_changed_attribute_of_a_buffer_is_detected(tmp_path, capsys):
    """One bit flipped in any attribute of a recorded buffer but its row counters (the last character of a text,
    the lowest bit of a number): train refuses the buffer in one line, whichever attribute it was."""
    from drive_irl.irl.buffer import COUNTERS

    f = tmp_path / "s.json"
    run_cli(["scenario", "make", "straight", "--length", "150", "--out", f], capsys)
    cfg = _small(tmp_path)
    good = tmp_path / "good.h5"
    assert run_cli(["record", "--scenario", f, "--config", cfg, "--max-cycles", "3", "--out", good], capsys)[0] == 0
    with h5py.File(good, "r") as g:
        names = [k for k in g.attrs if k not in (*COUNTERS, "n_cycles")]
    assert {"config", "recording_weights", "weights_name", "sources", "meta_sha256", "sources_sha256"} <= set(names)
    for name in names:

        def flip(h, name=name):
            v = h.attrs[name]
            v = v.decode() if isinstance(v, bytes) else v
            if isinstance(v, str):
                h.attrs[name] = v[:-1] + chr(ord(v[-1]) ^ 1) if v else "\x01"
            else:
                h.attrs[name] = int(v) ^ 1

        p = _damage(good, tmp_path / f"flip_{name}.h5", flip)
        code, out, err = run_cli(["train", p, "--epochs", "1", "--out", tmp_path / f"t_{name}"], capsys)
        assert code == 1 and len(err.strip().splitlines()) == 1 and "Traceback" not in err + out, (name, err)


def test_a_recording_that_runs_out_of_space_keeps_its_cycles_and_resumes_to_the_same_buffer(tmp_path, capsys,
                                                                                             monkeypatch):  # fmt: skip
    """The device fills up after two groups of cycles (the free space record checks before each write, made
    small): one line, exit 1, the committed cycles readable; with space again, --resume gives the buffer an
    uninterrupted recording gives."""
    import drive_irl.irl.buffer as bufmod

    f = tmp_path / "s.json"
    run_cli(["scenario", "make", "straight", "--length", "300", "--out", f], capsys)
    cfg = _small(tmp_path)
    args = ["record", "--scenario", f, "--config", cfg, "--max-cycles", "30"]
    assert run_cli([*args, "--out", tmp_path / "whole.h5"], capsys)[0] == 0
    real = _full_after(monkeypatch, 2)
    monkeypatch.setattr(bufmod, "GROUP_MAX", 4)  # several groups in this short recording
    part = tmp_path / "part.h5"
    code, _, err = run_cli([*args, "--out", part], capsys)
    lines = err.strip().splitlines()
    assert code == 1 and "no space left on its device" in lines[-1] and "--resume" in lines[-1], err
    assert "Traceback" not in err
    kept = read_buffer(part)
    assert 0 < kept.n_cycles < read_buffer(tmp_path / "whole.h5").n_cycles
    monkeypatch.setattr(os, "statvfs", real)
    code, _, err = run_cli([*args, "--out", part, "--resume"], capsys)
    assert code == 0, err
    a, b = read_buffer(part), read_buffer(tmp_path / "whole.h5")
    for name in ("features", "distance", "value", "offset", "count", "start_state", "t", "demo_index"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_plan_on_a_full_device_is_one_line_and_keeps_its_frames(tmp_path, capsys, monkeypatch):
    """plan whose device fills up after its first frames (the free space checked before each chunk of frames,
    made small): one line naming frames.h5, exit 1, no traceback, the frames written before readable."""
    from drive_irl.planner_warp.frames import read_frames

    f = tmp_path / "s.json"
    run_cli(["scenario", "make", "straight", "--length", "300", "--out", f], capsys)
    cfg = _small(tmp_path)
    _full_after(monkeypatch, 1)
    out = tmp_path / "run"
    code, _, err = run_cli(["plan", "--scenario", f, "--config", cfg, "--cycles", "40", "--out", out], capsys)
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("plan: ")]
    assert code == 1 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"error: {out / 'frames.h5'}: no space left on its device"), lines
    assert read_frames(out / "frames.h5").n == 16


def test_numbers_of_any_size_in_toml_files_are_one_line_naming_the_key(tmp_path, capsys):
    """A weights TOML with an integer of 400 digits (beyond float64) or of 5,000 (past Python's own limit), and
    a planner TOML that is /dev/zero: one line naming the file (and the key), exit 1, no traceback."""
    import re as _re

    f = tmp_path / "s.json"
    run_cli(["scenario", "make", "straight", "--length", "150", "--out", f], capsys)
    run_cli(["weights", "random", "--out", tmp_path / "w.toml"], capsys)
    text = (tmp_path / "w.toml").read_text()
    for digits, needle in ((400, "[weights] velocity_deviation: expected a finite number"), (5000, "malformed TOML")):
        w = tmp_path / f"w{digits}.toml"
        w.write_text(_re.sub(r"(velocity_deviation = )[^\n]*", r"\g<1>" + "9" * digits, text))
        code, out, err = run_cli(
            ["plan", "--scenario", f, "--weights", w, "--cycles", "1", "--out", tmp_path / "o"], capsys
        )
        assert code == 1 and needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    code, _, err = run_cli(["plan", "--scenario", f, "--config", "/dev/zero", "--out", tmp_path / "o"], capsys)
    assert code == 1 and "not a regular file; configuration files are read whole" in err, err


def test_every_writing_command_on_a_full_tmpfs_is_one_line(tmp_path, capsys):
    """A 300 KB tmpfs filled to its last kilobytes (mounted where this runs as root with the right to mount;
    skipped elsewhere): every command that writes says so in one line, exits 1, shows no traceback and leaves
    no temporary file."""
    import shutil

    tiny = tmp_path / "tiny"
    tiny.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=300k", "tmpfs", str(tiny)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        f = tmp_path / "s.json"
        cfg = _small(tmp_path)
        run_cli(["scenario", "make", "straight", "--length", "300", "--out", f], capsys)
        run_cli(["plan", "--scenario", f, "--config", cfg, "--cycles", "20", "--out", tmp_path / "run"], capsys)
        run_cli(["record", "--scenario", f, "--config", cfg, "--max-cycles", "5", "--out", tmp_path / "b.h5"], capsys)
        commands = [
            ["scenario", "make", "straight", "--length", "3000", "--out", tiny / "s.json"],
            ["scenario", "show", "--scenario", f, "--out", tiny / "s.png"],
            ["plan", "--scenario", f, "--config", cfg, "--out", tiny / "run"],
            ["render", tmp_path / "run", "--out", tiny / "d.gif"],
            ["record", "--scenario", f, "--config", cfg, "--out", tiny / "b.h5"],
            ["train", tmp_path / "b.h5", "--epochs", "3", "--out", tiny / "tr"],
            ["evaluate", "--scenario", f, "--config", cfg, "--weights", "expert", "--out", tiny / "ev"],
            ["import", "commonroad", "--sample", "--out", tiny / "imp"],
            ["demo", "--segment", "straight", "--config", cfg, "--out", tiny / "demo"],
        ]
        for args in commands:
            for p in tiny.iterdir():
                shutil.rmtree(p) if p.is_dir() else p.unlink()
            with open(tiny / "fill", "wb", buffering=0) as fh:  # all but a few kilobytes
                try:
                    while True:
                        fh.write(b"\0" * 4096)
                except OSError:
                    pass
            os.truncate(tiny / "fill", max(0, (tiny / "fill").stat().st_size - 16384))
            code, out, err = run_cli(args, capsys)
            lines = [ln for ln in err.strip().splitlines() if ln.startswith("error: ")]
            assert code == 1 and len(lines) == 1 and "Traceback" not in err + out, (args[:2], err[-800:])
            assert "space" in lines[0], (args[:2], lines)
            assert not [p for p in tiny.rglob("*") if ".tmp" in p.name], (args[:2], list(tiny.rglob("*")))
    finally:
        subprocess.run(["umount", str(tiny)], capture_output=True)


def test_a_damaged_archive_and_an_overlong_out_name_are_one_line(tmp_path, capsys):
    """A .tar.xz cut short as a dataset source, and an --out name of 300 characters: one line, exit 1."""
    import tarfile

    xml = DATA / "USA_US101-4_1_T-1.xml"
    whole = tmp_path / "a.tar.xz"
    with tarfile.open(whole, "w:xz") as tf:
        tf.add(xml, arcname=xml.name)
    cut = tmp_path / "cut.tar.xz"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    args = ["import", "manifest", cut, "--train", "U*", "--test", "V*", "--out", tmp_path / "m.toml"]
    code, _, err = run_cli(args, capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1 and str(cut) in err and "Traceback" not in err, err
    f = tmp_path / "s.json"
    run_cli(["scenario", "make", "straight", "--length", "150", "--out", f], capsys)
    code, _, err = run_cli(["plan", "--scenario", f, "--cycles", "1", "--out", tmp_path / ("x" * 300)], capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
