"""Checkouts' expansion and cycle timed alternately on one GPU: for each variant (a checkout's directory, with
``:R`` a copy of it whose `expand` kernel carries ``cuda_max_registers=R``) the expansion alone (the first full
layer), the full cycle as a CUDA graph at 4,096 x 64 and 65,536 x 64, and the bench's traffic case (32
vehicles), each variant in a process of its own, alternating over ROUNDS; the policy sets' features and
distances are hashed, so the variants can be checked to plan the same; BATCHES=8,64,256 adds the batched cycle
at 4,096 x 64 for those B (each slot its own start time and cycle index).
Usage: python tools/expand_ab.py OUT.json VARIANT[,VARIANT...] [ROUNDS=2], e.g. .gpu/b/base,.,.:80"""

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

CODE = r"""
import hashlib, json, sys
import numpy as np
import warp as wp
from drive_irl.benchmarks.bench import _start, _timeit, bench_traffic, planned_once
from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
from drive_irl.planner_warp.planner import Planner
from drive_irl.planner_warp.warp_init import init_warp
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize
init_warp()
import os
dev = wp.get_device(os.environ.get("DEVICE", "cuda:0"))
sc = make("curvy", 5, length_m=600.0)
fmap = rasterize(sc)
theta = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
od, start = sc.demonstrations[0].odometry, _start(sc)
out = {}
for n in [int(x) for x in os.environ.get("SIZES", "4096,65536").split(",")]:
    cfg = Config(PlannerConfig(budget=n, actions_lon=8, actions_lat=8))
    pl, _, mid = planned_once(cfg, fmap, sc, theta, od, start, dev)
    e = _timeit(lambda: pl.launch_expand(mid), dev, 20)
    pl.set_inputs(start, theta, 10.0, 0, od)
    pl.use_graph = dev.is_cuda
    g = _timeit(pl.run_cycle, dev, 20)
    ps = pl.read_policy_set(start, trajectories=False)
    h = hashlib.sha256(np.ascontiguousarray(ps.features).tobytes() + np.ascontiguousarray(ps.distance).tobytes())
    out[str(n)] = {"expand_ms": e["median_ms"], "cycle_graph_ms": g["median_ms"], "digest": h.hexdigest()[:16]}
    del pl
# batched cycles at 4,096 x 64 (BATCHES, e.g. 8,64,256): a launch sequence's time per cycle, the sets hashed
from drive_irl.planner_warp.planner import CycleRequest
for b in [int(x) for x in os.environ.get("BATCHES", "").split(",") if x]:
    cfg = Config(PlannerConfig(budget=4096, actions_lon=8, actions_lat=8))
    pl = Planner(cfg, fmap, sc.stop_lines, str(dev), batch=b)
    pl.set_batch([CycleRequest(start, theta, 10.0 + 0.2 * i, i, od) for i in range(b)])
    g = _timeit(pl.run_cycle, dev, 10)
    h = hashlib.sha256()
    for ps in pl.read_policy_sets([start] * b, trajectories=False):
        h.update(np.ascontiguousarray(ps.features).tobytes() + np.ascontiguousarray(ps.distance).tobytes())
    out[f"batch_{b}"] = {"ms_per_cycle": g["median_ms"] / b, "digest": h.hexdigest()[:16]}
    del pl
# the policy set among the bench's 32 vehicles, hashed (TRAFFIC=0 leaves the vehicles out)
from drive_irl.benchmarks.bench import dense_traffic
from drive_irl.world.traffic import traffic_inputs
if os.environ.get("TRAFFIC", "1") == "1":
    n = int(os.environ.get("SIZES", "4096,65536").split(",")[0])
    cfg = Config(PlannerConfig(budget=n, actions_lon=8, actions_lat=8))
    hw = make("highway", 5, length_m=800.0)
    s0 = _start(hw)
    hw = dense_traffic(hw, s0, 10.0, cfg.traffic.max_vehicles)
    pl = Planner(cfg, rasterize(hw), (), str(dev))
    pl.set_inputs(s0, theta, 10.0, 0, hw.demonstrations[0].odometry, traffic_inputs(hw.vehicles, s0, 10.0, cfg))
    pl.run_cycle()
    ps = pl.read_policy_set(s0, trajectories=False)
    h = hashlib.sha256(np.ascontiguousarray(ps.features).tobytes() + np.ascontiguousarray(ps.distance).tobytes())
    out["traffic_digest"] = h.hexdigest()[:16]
    del pl
    tr = bench_traffic(dev, True, lambda s: None)
    out["traffic"] = {
        "with_ms": tr["cycle_with_vehicles"]["median_ms"],
        "without_ms": tr["cycle_without_vehicles"]["median_ms"],
        "ratio": tr["ratio"],
        "batched_ratio": tr.get("batched", {}).get("ratio"),
    }
print("RESULT " + json.dumps(out))
"""

MARK = "@wp.kernel(enable_backward=False)\ndef expand("


def variant(spec: str, tmp: Path) -> Path:
    """The checkout of `spec` (DIR or DIR:R): DIR itself, or a copy whose expand kernel is capped at R registers."""
    root, _, cap_s = spec.partition(":")
    if not cap_s:
        return Path(root).resolve()
    cap = int(cap_s)
    dst = tmp / f"v{abs(hash(spec))}"
    if dst.exists():
        return dst
    shutil.copytree(root, dst, ignore=shutil.ignore_patterns(".git", ".gpu", ".venv", "runs", "out", "__pycache__"))
    src = dst / "kernels" / "expansion.py"
    text = src.read_text()
    assert MARK in text, "the expand kernel's decorator moved"
    src.write_text(text.replace(MARK, f"@wp.kernel(enable_backward=False, cuda_max_registers={cap})\ndef expand("))
    return dst


def main() -> None:
    out_path = Path(sys.argv[1])
    caps = sys.argv[2].split(",")
    rounds = int(sys.argv[3]) if len(sys.argv) > 3 else 2
    res: dict = {str(c): [] for c in caps}
    with tempfile.TemporaryDirectory() as tmp:
        paths = {c: variant(c, Path(tmp)) for c in caps}
        for r in range(rounds):
            for c in caps:
                env = {**os.environ, "PYTHONPATH": f"{paths[c]}:{os.environ.get('WARP_SITE', '/tmp/site')}"}
                p = subprocess.run([sys.executable, "-c", CODE], cwd=paths[c], capture_output=True, text=True, env=env)
                line = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")]
                if not line:
                    print(f"{c}: failed\n{p.stderr[-2000:]}")
                    continue
                d = json.loads(line[0][7:])
                res[str(c)].append(d)
                print(f"round {r} {c}: " + json.dumps(d))
                out_path.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
