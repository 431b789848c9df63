"""The planner's memory estimate against what it really takes: a fresh process builds a planner, plans one cycle and
reports the memory it took (the median of three such planners, one after the other) (CUDA: the device memory pool
in use; CPU: the growth of the resident anonymous memory), beside
:func:`drive_irl.planner_warp.planner.estimate_bytes`.

Usage: python -m drive_irl.benchmarks.memory BUDGET ACTIONS DEVICE   (one JSON line)"""

from __future__ import annotations

import ctypes
import gc
import json
import subprocess
import sys

import numpy as np

REPEATS = 3
"""planners counted, one after the other, in one measurement"""


def _trim() -> None:
    """Return the C heap's free pages to the system (glibc's malloc_trim; nothing elsewhere)."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _no_huge_pages() -> None:
    """Turn transparent huge pages off for this process (Linux's PR_SET_THP_DISABLE): where they are on for
    every allocation, each array's resident memory rounds up to 2 MiB pages and the count says more than was
    allocated."""
    try:
        ctypes.CDLL("libc.so.6").prctl(41, 1, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _rss() -> int:
    """The resident anonymous memory (the heap): file-backed pages, such as the parts of shared libraries a
    first call touches, count in the whole resident set as the page cache allows and would make it noisy."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("RssAnon:"):
                return int(line.split()[1]) * 1024
    raise OSError("no RssAnon in /proc/self/status")


def _measure(budget: int, actions: int, device: str) -> dict:
    _no_huge_pages()
    import warp as wp

    from drive_irl.benchmarks.bench import _start, split_actions
    from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
    from drive_irl.planner_warp.planner import Planner, estimate_bytes
    from drive_irl.planner_warp.warp_init import init_warp
    from drive_irl.world.generators import make
    from drive_irl.world.maps import rasterize

    init_warp()
    dev = wp.get_device(device)
    sc = make("curvy", 5, length_m=600.0)
    fmap = rasterize(sc)
    theta = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    lon, lat = split_actions(actions)
    cfg = Config(PlannerConfig(budget=budget, actions_lon=lon, actions_lat=lat))
    # The same planner once before the count: the kernels are compiled or loaded and every one-time allocation of
    # the process made (compiling frees much memory that later allocations would reuse unseen), then the heap's
    # free pages go back to the system.
    first = Planner(cfg, fmap, sc.stop_lines, device)
    first.plan(_start(sc), theta, 10.0, 0, sc.demonstrations[0].odometry, trajectories=False)
    del first
    used = (lambda: wp.get_mempool_used_mem_current(dev)) if dev.is_cuda else _rss
    # then REPEATS planners one after the other, each counted from a trimmed heap: the median of their counts
    # (the system's own bookkeeping, a page the allocator keeps or another thread's, can disturb one count)
    counts = []
    for _ in range(REPEATS):
        gc.collect()
        _trim()
        wp.synchronize_device(dev)
        before = used()
        pl = Planner(cfg, fmap, sc.stop_lines, device)
        pl.plan(_start(sc), theta, 10.0, 0, sc.demonstrations[0].odometry, trajectories=False)
        wp.synchronize_device(dev)
        counts.append(used() - before)
        del pl
    measured = float(np.median(counts))
    estimate = estimate_bytes(cfg, fmap.data.shape[0] * fmap.data.shape[1])
    return {
        "states": budget,
        "actions": actions,
        "device": str(dev),
        "what": "device memory pool in use" if dev.is_cuda else "resident anonymous memory growth",
        "estimate_mib": estimate / 2**20,
        "measured_mib": measured / 2**20,
        "estimate_over_measured": estimate / max(measured, 1),
        "counts_mib": [c / 2**20 for c in counts],
    }


def measure(budget: int, actions: int, device: str, timeout_s: float = 600.0) -> dict:
    """Run the measurement in a fresh process (so that nothing allocated before counts) and return its result."""
    out = subprocess.run(
        [sys.executable, "-m", "drive_irl.benchmarks.memory", str(budget), str(actions), device],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    print(json.dumps(_measure(int(sys.argv[1]), int(sys.argv[2]), sys.argv[3])))
