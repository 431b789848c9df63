"""Where a recording's host time goes: ``drive-irl bench``'s record case (one curvy road, its first
demonstration's cycles over and over, the expert weights) under cProfile, after a warm-up; prints cycles per
second and the functions with the most own time and the most time including callees. The profile covers the
main thread (the writer thread's share shows mixed into it, and cProfile's overhead inflates the small host
functions): tools/record_parts.py times the planning and the writer each alone.

Usage: python tools/record_profile.py [DEVICE (cuda:0 if present)] [CYCLES (300)] [BATCH (from memory)] [OUT.prof]"""

from __future__ import annotations

import cProfile
import pstats
import sys

import warp as wp

from drive_irl.benchmarks.bench import _record_run, record_case
from drive_irl.planner_warp.warp_init import init_warp
from drive_irl.world.generators import make


def main(device: str | None = None, cycles: int = 300, batch: int | None = None, out: str | None = None) -> None:
    init_warp()
    dev = wp.get_device(device or ("cuda:0" if wp.is_cuda_available() else "cpu"))
    cfg, theta = record_case(dev)
    n, a = cfg.planner.budget, cfg.planner.actions
    sc = make("curvy", 5, length_m=600.0)
    _record_run(sc, cfg, theta, dev, 8, batch)  # compilation, graph capture
    prof = cProfile.Profile()
    prof.enable()
    r = _record_run(sc, cfg, theta, dev, cycles, batch)
    prof.disable()
    print(f"{dev.name}: {n} x {a}, batch {r['batch']}: {r['cycles_per_s']:.1f} cycles/s, "
          f"{r['file_bytes_per_cycle'] / 1e3:.0f} kB a cycle")  # fmt: skip
    st = pstats.Stats(prof)
    st.sort_stats("tottime").print_stats(25)
    st.sort_stats("cumulative").print_stats(35)
    if out:
        st.dump_stats(out)


if __name__ == "__main__":
    args = sys.argv[1:]
    main(
        args[0] if args else None,
        int(args[1]) if len(args) > 1 else 300,
        int(args[2]) if len(args) > 2 and args[2] != "auto" else None,
        args[3] if len(args) > 3 else None,
    )
