"""Where a recording's time goes, each part timed alone: the planning (playback cycles in batches and their
buffer records, no file), the buffer's writer (those records written in groups of GROUP_MAX as its thread writes
them), and both together (the bench's record case: one curvy road, its first demonstration's cycles over and
over, the expert weights). The slower of the first two bounds the third.
Usage: python tools/record_parts.py [DEVICE (cuda:0 if present)] [CYCLES (2048)] [BATCH (256)] [OUT.json]"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import warp as wp

from drive_irl.benchmarks.bench import _record_run, record_case
from drive_irl.irl.buffer import GROUP_MAX, BufferWriter, policy_chunk
from drive_irl.irl.record import Playback, cycle_record, cycle_times
from drive_irl.planner_warp.warp_init import init_warp
from drive_irl.world.generators import make


def main(device: str | None = None, cycles: int = 2048, batch: int = 256, out: str | None = None) -> dict:
    init_warp()
    dev = wp.get_device(device or ("cuda:0" if wp.is_cuda_available() else "cpu"))
    cfg, theta = record_case(dev)
    n, a = cfg.planner.budget, cfg.planner.actions
    sc = make("curvy", 5, length_m=600.0)
    demo = sc.demonstrations[0]
    times = cycle_times(demo, cfg)
    items = [(demo, float(times[c % len(times)]), c) for c in range(cycles)]
    pb = Playback(sc, cfg, str(dev), batch, threads=1)
    for _ in pb.cycles(items[: pb.planner.B], theta):  # compilation, graph capture
        pass
    t0 = time.perf_counter()
    recs = [cycle_record(r, t, 0, cfg) for (_, t, _), r in zip(items, pb.cycles(items, theta), strict=True)]
    planning = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        attrs = {"recording_weights": "[]", "config": "{}"}
        with BufferWriter(Path(d) / "w.h5", attrs, chunk_policies=policy_chunk(n)) as buf:
            buf.source_index(sc.id, demo.id)
            t0 = time.perf_counter()
            for lo in range(0, len(recs), GROUP_MAX):
                buf._write(recs[lo : lo + GROUP_MAX])
            writing = time.perf_counter() - t0
    del recs
    both = _record_run(sc, cfg, theta, dev, cycles, batch)
    res = {
        "device": dev.name,
        "size": [n, a],
        "batch": pb.planner.B,
        "cycles": cycles,
        "planning_cycles_per_s": cycles / planning,
        "writer_cycles_per_s": cycles / writing,
        "record_cycles_per_s": both["cycles_per_s"],
        "file_bytes_per_cycle": both["file_bytes_per_cycle"],
    }
    print(json.dumps(res, indent=1))
    if out:
        Path(out).write_text(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    args = sys.argv[1:]
    main(
        args[0] if args else None,
        int(args[1]) if len(args) > 1 else 2048,
        int(args[2]) if len(args) > 2 else 256,
        args[3] if len(args) > 3 else None,
    )
