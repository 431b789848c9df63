"""Checkouts' `record` timed alternately on one device: for each variant (a checkout's directory) the bench's
recording case (one curvy road, its first demonstration's cycles over and over, the expert weights, HDF5
included) in a process of its own, alternating over ROUNDS; the recorded features, distances and demonstration
sets are hashed, so the variants can be checked to record the same.
Usage: python tools/record_ab.py OUT.json VARIANT[,VARIANT...] [ROUNDS=2] [CYCLES=2048] [BATCH=256]
(DEVICE: cuda:0 where present, else cpu; on the CPU 512 x 32, else 4,096 x 64)"""

import json
import sys
from pathlib import Path

from ab_run import run_variant

CODE = r"""
import json, os, sys
import warp as wp
from drive_irl.benchmarks.bench import _record_run, split_actions
from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
from drive_irl.planner_warp.warp_init import init_warp
from drive_irl.world.generators import make
init_warp()
dev = wp.get_device(os.environ.get("DEVICE") or ("cuda:0" if wp.is_cuda_available() else "cpu"))
n, a = (4096, 64) if dev.is_cuda else (512, 32)  # as bench.record_case (older checkouts lack it)
lon, lat = split_actions(a)
cfg = Config(PlannerConfig(budget=n, actions_lon=lon, actions_lat=lat))
sc = make("curvy", 5, length_m=600.0)
theta = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
r = _record_run(sc, cfg, theta, dev, int(sys.argv[1]), int(sys.argv[2]))
print(json.dumps({"device": dev.name, "size": [n, a], **{k: v for k, v in r.items() if k != "kept"}}))
"""


def main(out: str, variants: str, rounds: int = 2, cycles: int = 2048, batch: int = 256) -> None:
    res: dict = {}
    for rnd in range(rounds):
        for v in variants.split(","):
            r = run_variant(v, CODE, [str(cycles), str(batch)])
            res.setdefault(v, []).append(r)
            print(f"round {rnd} {v}: {r['cycles_per_s']:.1f} cycles/s (B = {r['batch']}), digest {r['digest'][:16]}")
    Path(out).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], a[1], *(int(x) for x in a[2:5]))
