"""Where the vehicles' time in a cycle goes: the bench's traffic case (4,096 x 64 on CUDA, 32 vehicles, alone and
B cycles a launch sequence) with kernels/expansion.py of HEAD (BASE_REV: another revision, BASE_FILE: a file),
of the working tree and of the working tree without its vehicle loop (the floor), each in a copy of this
checkout. DEVICE: the Warp device (default cuda:0); SCENE=FILE.json: a recorded car's cycle among its traffic
instead; SPLIT=DATA:LOCATION/SPLIT also records that split of configs/ngsim.toml among its vehicles (and with
SPLIT_ZERO=1 without them; SPLIT_FILES, SPLIT_CYCLES, SPLIT_CONFIG: fewer files, cycles a car, another
planner). Usage: python tools/traffic_probe.py OUT.json [VARIANT...]"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = (ROOT / "kernels" / "expansion.py").read_text()
BASE = os.environ.get("BASE_REV", "HEAD")
if os.environ.get("BASE_FILE"):  # where the checkout travels without its history
    HEAD = Path(os.environ["BASE_FILE"]).read_text()
else:
    HEAD = subprocess.run(
        ["git", "show", f"{BASE}:kernels/expansion.py"], cwd=ROOT, capture_output=True, text=True
    ).stdout
A = SRC.index("    mm = vmask\n")
B = SRC.index("    out = wp.vec4(0.0, 0.0, 0.0, hit)\n")
VARIANTS = {"head": HEAD, "this": SRC, "none": SRC[:A] + SRC[B:]}

RUN = """
import json, sys, hashlib
import warp as wp
from drive_irl.benchmarks.bench import bench_traffic
from drive_irl.planner_warp.warp_init import init_warp
init_warp()
import os
dev = wp.get_device(os.environ.get("DEVICE", "cuda:0"))
if os.environ.get("SCENE"):  # a recorded car's cycle among its NGSIM traffic instead of the bench's dense scene
    import numpy as np
    from drive_irl.benchmarks.bench import _timeit, split_actions
    from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
    from drive_irl.planner_warp.planner import Planner
    from drive_irl.world.maps import rasterize
    from drive_irl.world.scenario import read_scenario
    from drive_irl.world.traffic import traffic_inputs
    n, a = (4096, 64) if dev.is_cuda else (512, 32)
    lon, lat = split_actions(a)
    cfg = Config(PlannerConfig(budget=n, actions_lon=lon, actions_lat=lat))
    sc = read_scenario(os.environ["SCENE"])
    theta = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    cands = []
    for d in sc.demonstrations:
        t0 = float(d.odometry.t[0]) + 0.5
        s0 = d.odometry.at(t0)
        st = {k: float(s0[k][0]) for k in ("x", "y", "yaw", "v", "a", "delta")}
        cands.append((traffic_inputs(sc.vehicles, st, t0, cfg, exclude=d.id), st, t0, d))
    tr, st, t0, d = max(cands, key=lambda c: c[0].n)
    pl = Planner(cfg, rasterize(sc), (), str(dev))
    r = {"vehicles": tr.n}
    for name, x in (("without", None), ("with", tr)):
        pl.set_inputs(st, theta, t0, 0, d.odometry, x)
        pl.graph = None
        r[f"cycle_{name}_vehicles"] = _timeit(pl.run_cycle, dev, 10)
        ps = pl.read_policy_set(st, trajectories=False)
        r[f"valid_{name}_vehicles"] = ps.valid_candidates.tolist()
        r[f"set_{name}_vehicles"] = hashlib.sha1(ps.features.tobytes() + ps.value.tobytes()).hexdigest()[:12]
    r["valid_digest"] = hashlib.sha1(json.dumps(r.pop("valid_with_vehicles")).encode()).hexdigest()[:12]
    r.pop("valid_without_vehicles")
    print(json.dumps(r))
    sys.exit(0)
r = bench_traffic(dev, False, lambda s: print(s, file=sys.stderr))
if os.environ.get("SPLIT"):  # real playback: a split recorded among its vehicles and without them (cached inputs)
    import time
    from dataclasses import replace
    from pathlib import Path
    from drive_irl.config import configs_dir, load_config, random_weights
    from drive_irl.experiments.dataset import read_manifest, scenarios
    from drive_irl.irl.record import InputCache, record
    from drive_irl.world.scenario import read_scenario
    data, split = os.environ["SPLIT"].split(":")
    cfg0 = load_config(configs_dir() / os.environ.get("SPLIT_CONFIG", "planner.toml"))
    m = read_manifest(configs_dir() / "ngsim.toml", data)
    loc, part = split.split("/")
    files = scenarios(m, m.locations[loc][part], Path("/tmp/probe_scen"), cfg0.planner.horizon_s)
    files = files[: int(os.environ.get("SPLIT_FILES", len(files)))]
    jobs = [(sc, None) for sc in map(read_scenario, files) if sc.demonstrations]
    w = random_weights(7, cfg0.features.set)
    inputs = InputCache()
    for mv in (32, 0) if os.environ.get("SPLIT_ZERO") else (32,):
        cfg = replace(cfg0, traffic=replace(cfg0.traffic, max_vehicles=mv))
        for name in ("first", "cached"):
            t0 = time.perf_counter()
            st = record(jobs, cfg, w, "/tmp/probe_rec.h5", str(dev), overwrite=True, inputs=inputs,
                        max_cycles=int(os.environ.get("SPLIT_CYCLES", 0)) or None)
            r[f"record_{mv}_{name}_cycles_per_s"] = st.cycles / (time.perf_counter() - t0)
            print(f"max_vehicles {mv} {name}: {r[f'record_{mv}_{name}_cycles_per_s']:.0f} cycles/s", file=sys.stderr)
r["valid_digest"] = hashlib.sha1(json.dumps(r.pop("valid_with_vehicles")).encode()).hexdigest()[:12]
r.pop("valid_without_vehicles", None)
print(json.dumps(r))
"""


def main() -> None:
    out = Path(sys.argv[1])
    names = sys.argv[2:] or list(VARIANTS)
    res = {}
    for name in names:
        d = Path(f"/tmp/probe_{name}")
        shutil.rmtree(d, ignore_errors=True)
        shutil.copytree(ROOT, d, ignore=shutil.ignore_patterns(".git", ".gpu", ".venv", "__pycache__"))
        (d / "kernels" / "expansion.py").write_text(VARIANTS[name])
        env = {**os.environ, "PYTHONPATH": f"{os.environ.get('WARP_SITE', '/tmp/site')}:{d}"}
        p = subprocess.run([sys.executable, "-c", RUN], cwd=d, env=env, capture_output=True, text=True, timeout=1200)
        line = p.stdout.strip().splitlines()[-1] if p.returncode == 0 and p.stdout.strip() else None
        res[name] = json.loads(line) if line else {"error": p.stderr[-2000:]}
        r = res[name]
        if "error" in r:
            print(name, "failed:", r["error"][-600:])
        else:
            bt = r.get("batched", {})
            one, none = r["cycle_with_vehicles"]["median_ms"], r["cycle_without_vehicles"]["median_ms"]
            print(
                f"{name}: single {one:.3f} / {none:.3f} ms,"
                f" batched {bt.get('with_vehicles_ms_per_cycle', 0):.3f}"
                f" / {bt.get('without_vehicles_ms_per_cycle', 0):.3f}"
                " ms a cycle,"
                f" valid {r['valid_digest']}; "
                + ", ".join(f"{k} {v:.0f}" for k, v in r.items() if k.startswith("record_")),
                flush=True,
            )
        out.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
