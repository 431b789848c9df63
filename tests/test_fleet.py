"""Recording fleets on Ray: a 2-worker local cluster records the same buffer as one process, with one worker
killed mid-way (its task runs again), and the manifest reads as one buffer everywhere a buffer is read."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from drive_irl.irl.buffer import read_buffer

from .conftest import run_cli

ARRAYS = ("features", "distance", "value", "offset", "count", "demo_offset", "demo_count", "demo_index",
          "selected", "start_state", "t", "source", "best_distance", "fallback")  # fmt: skip


def assert_same_buffer(a, b):
    for k in ARRAYS:
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert a.sources == b.sources


@pytest.fixture(scope="module")
def scenarios(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    (d / "small.toml").write_text("[planner]\nbudget = 64\nactions_lon = 4\nactions_lat = 4\nhorizon_steps = 4\n")
    args = []
    for seed in (1, 2, 3):
        f = d / f"c{seed}.json"
        code = subprocess.run(
            [sys.executable, "-m", "drive_irl.cli.main", "scenario", "make", "curvy", "--seed", str(seed),
             "--length", "300", "--driver", "calm", "--driver", "sporty", "--out", str(f)],
            capture_output=True,
        ).returncode  # fmt: skip
        assert code == 0
        args += ["--scenario", str(f)]
    return d, args + ["--config", str(d / "small.toml"), "--max-cycles", "12"]


def test_two_workers_record_what_one_process_records_with_a_worker_killed(scenarios, capsys):
    d, args = scenarios
    code, _, err = run_cli(["record", *args, "--out", d / "one.h5"], capsys)
    assert code == 0, err
    fleet = subprocess.Popen(
        [sys.executable, "-m", "drive_irl.cli.main", "record", *args, "--workers", "2", "--out", str(d / "two.h5")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    # the workers start Ray, import and load the kernels before their first task: minutes on a loaded machine
    killed, deadline = None, time.time() + 540
    while fleet.poll() is None and killed is None and time.time() < deadline:
        for f in (d / "two.h5.shards").glob("shard-*.h5.*.tmp") if (d / "two.h5.shards").is_dir() else ():
            m = re.search(r"\.h5\.(\d+)\.tmp$", f.name)
            if m:
                killed = int(m.group(1))
                os.kill(killed, signal.SIGKILL)  # a worker dies in the middle of its task
                break
        time.sleep(0.02)
    out, err = fleet.communicate(timeout=300)
    assert fleet.returncode == 0, err[-2000:]
    assert killed is not None, "no task was seen running"
    assert not list((d / "two.h5.shards").glob("*.tmp")), "what the dead worker left is cleaned up"
    one, two = read_buffer(d / "one.h5"), read_buffer(d / "two.h5")
    assert one.n_cycles == 72
    assert_same_buffer(one, two)
    # the manifest is a buffer for train and diagnose too; a changed shard is refused in one line
    code, _, err = run_cli(["diagnose", d / "two.h5", "--iterations", "5"], capsys)
    assert code == 0, err
    shard = sorted((d / "two.h5.shards").glob("shard-*.h5"))[0]
    shard.write_bytes(shard.read_bytes() + b"\0")
    code, _, err = run_cli(["train", d / "two.h5", "--epochs", "1", "--out", d / "t"], capsys)
    assert code == 1 and "does not match its checksum" in err and len(err.strip().splitlines()) == 1
    # --resume records again only the shard that no longer matches its checksum
    r = subprocess.run(
        [sys.executable, "-m", "drive_irl.cli.main", "record", *args, "--workers", "2", "--resume",
         "--out", str(d / "two.h5")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert "24 new cycles (48 already there)" in r.stdout, r.stdout
    assert_same_buffer(one, read_buffer(d / "two.h5"))
