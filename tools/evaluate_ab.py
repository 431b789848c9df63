"""Checkouts' `evaluate` timed alternately on one device: for each variant (a checkout's directory) the
evaluation of three rewards (expert, random_7, random_8) on scenario files (log replay among their recorded
vehicles, the default planner: paper scale on CUDA), in a process of its own after a warm-up on the first
file, alternating over ROUNDS; every reward's optimal-policy distance, collision and along/across errors are
hashed, so the variants can be checked to evaluate the same.
Usage: python tools/evaluate_ab.py OUT.json VARIANT[,VARIANT...] ROUNDS SCENARIO.json...
(DEVICE: cuda:0 where present, else cpu; MAX_CYCLES: per demonstration, default 20; CONFIG: a planner TOML)"""

import json
import sys
from pathlib import Path

from ab_run import run_variant

CODE = r"""
import hashlib, json, os, sys, time
import numpy as np
import warp as wp
from drive_irl.config import Config, configs_dir, load_config, load_weights, random_weights
from drive_irl.irl.evaluate import evaluate
from drive_irl.planner_warp.warp_init import init_warp
from drive_irl.world.scenario import read_scenario
init_warp()
dev = os.environ.get("DEVICE") or ("cuda:0" if wp.is_cuda_available() else "cpu")
cfg = load_config(os.environ.get("CONFIG") or configs_dir() / "planner.toml")
expert = load_weights(configs_dir() / "weights" / "expert.toml")
fs = cfg.features.set
ws = {"expert": expert, "random_7": random_weights(7, fs), "random_8": random_weights(8, fs)}
scs = [read_scenario(p) for p in sys.argv[1:]]
mc = int(os.environ.get("MAX_CYCLES", "20"))
evaluate([(scs[0], None)], cfg, ws, expert, dev, max_cycles=2)  # compilation, graph capture
t0 = time.perf_counter()
res = evaluate([(sc, None) for sc in scs], cfg, ws, expert, dev, max_cycles=mc)
dt = time.perf_counter() - t0
h = hashlib.sha256()
for name in ws:
    for k in ("optimal_distance", "vehicle_collision", "optimal_along", "optimal_across", "expected_distance"):
        h.update(np.ascontiguousarray(np.asarray(res[name][k], dtype=np.float64)).tobytes())
n = len(res["expert"]["optimal_distance"])
print(json.dumps({"device": str(wp.get_device(dev).name), "seconds": dt, "cycles": n, "rewards": len(ws),
                  "cycles_per_s": n * len(ws) / dt, "digest": h.hexdigest()}))
"""


def main(out: str, variants: str, rounds: int, scenarios: list[str]) -> None:
    res: dict = {}
    files = [str(Path(s).resolve()) for s in scenarios]
    for rnd in range(rounds):
        for v in variants.split(","):
            r = run_variant(v, CODE, files)
            res.setdefault(v, []).append(r)
            rate = f"{r['cycles_per_s']:.1f} reward-cycles/s"
            print(f"round {rnd} {v}: {r['seconds']:.1f} s, {rate}, digest {r['digest'][:16]}")
    Path(out).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], a[1], int(a[2]), a[3:])
