"""Kill a buffer writer at random moments and check every buffer it leaves.

    python tools/kill_stress.py [RUNS]

Each run starts a writer that appends synthetic cycles as fast as it can (a group written per cycle, the worst
case for the file), kills it with SIGKILL after 0.2 to 1.5 s and reads the buffer. Prints how many buffers
could not be read and the range of cycles they held."""

from __future__ import annotations

import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def write_forever(path: str, seed: int) -> None:
    from drive_irl.irl.buffer import BufferWriter, CycleRecord
    from drive_irl.layout import K

    rng = np.random.default_rng(seed)
    with BufferWriter(path, {"recording_weights": "[]", "config": "{}"}, flush_s=0.0) as w:
        src, i = w.source_index("s", "d"), 0
        while True:
            n = int(rng.integers(50, 400))
            feats = rng.normal(size=(n, K)).astype(np.float32)
            dist, val = rng.random(n).astype(np.float32), rng.random(n).astype(np.float32)
            w.append(CycleRecord(feats, dist, val, np.arange(3, dtype=np.int32), 0, np.zeros(6), float(i), src, 0.1))
            i += 1
            if i == 1:
                print("started", flush=True)


def main(runs: int) -> None:
    from drive_irl.errors import InputError
    from drive_irl.irl.buffer import read_buffer

    bad, held = 0, []
    with tempfile.TemporaryDirectory() as d:
        for k in range(runs):
            p = Path(d) / f"b{k}.h5"
            proc = subprocess.Popen([sys.executable, __file__, "--write", str(p), str(k)], stdout=subprocess.PIPE)
            proc.stdout.readline()
            time.sleep(random.Random(k).uniform(0.2, 1.5))
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            try:
                held.append(read_buffer(p).n_cycles)
            except InputError as e:
                bad += 1
                print(f"run {k}: {e}")
            p.unlink()
    print(f"{bad}/{runs} buffers unreadable; the others held {min(held, default=0)} to {max(held, default=0)} cycles")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--write"]:
        write_forever(sys.argv[2], int(sys.argv[3]))
    else:
        main(int(sys.argv[1]) if len(sys.argv) > 1 else 40)
