"""Add the constant-velocity and CTRV baselines to an evaluation's per_cycle.csv written before evaluate reported
them: for every row (scenario, demonstration, t) the extrapolation distance of drive_irl.irl.evaluate, and the
mean over cycles with the reduction of every reward function against each baseline (95 % interval over cars).
Usage: python tools/rescore_baselines.py PER_CYCLE.csv SCENARIO_DIR [PLANNER.toml]"""

import csv
import sys
from pathlib import Path

import numpy as np

from drive_irl.config import configs_dir, load_config
from drive_irl.irl.evaluate import bootstrap_reduction, extrapolation_distance
from drive_irl.world.scenario import read_scenario


def main():
    rows = list(csv.DictReader(open(sys.argv[1])))
    folder = Path(sys.argv[2])
    cfg = load_config(Path(sys.argv[3]) if len(sys.argv) > 3 else configs_dir() / "demo.toml")
    scs = {}
    base = {"constant_velocity": [], "ctrv": []}
    for r in rows:
        sc = scs.get(r["scenario"]) or scs.setdefault(r["scenario"], read_scenario(folder / f"{r['scenario']}.json"))
        od = sc.demo(r["demonstration"]).odometry
        for name, turn in (("constant_velocity", False), ("ctrv", True)):
            base[name].append(extrapolation_distance(od, float(r["t"]), cfg, turn))
    cars = np.array([f"{r['scenario']}/{r['demonstration']}" for r in rows])
    names = [k[: -len("_distance")] for k in rows[0] if k.endswith("_distance")]
    dist = {n: np.array([float(r[f"{n}_distance"]) for r in rows]) for n in names}
    dist.update({k: np.array(v) for k, v in base.items()})
    print(f"{len(rows)} cycles, {len(set(cars))} cars")
    for n, d in dist.items():
        print(f"{n}: {d.mean():.3f} m")
    seeds = [n[len("irl_random_") :] for n in names if n.startswith("irl_random_") and f"random_{n[11:]}" in dist]
    if seeds:  # the seeds' mean, cycle by cycle, as experiments.runs.pooled_reduction
        a = np.mean([dist[f"irl_random_{s}"] for s in seeds], axis=0)
        b = np.mean([dist[f"random_{s}"] for s in seeds], axis=0)
        lo, hi = bootstrap_reduction(a, b, cars)
        print(
            f"random over seeds {', '.join(seeds)}: {b.mean():.3f} m, IRL(random) {a.mean():.3f} m, "
            f"{-100 * (1 - a.mean() / b.mean()):+.0f} % ({-100 * hi:+.0f} to {-100 * lo:+.0f} %)"
        )
    for b in base:
        for n in names:
            lo, hi = bootstrap_reduction(dist[n], dist[b], cars)
            red = 1 - dist[n].mean() / dist[b].mean()
            print(f"{n} vs {b}: {-100 * red:+.0f} % ({-100 * hi:+.0f} to {-100 * lo:+.0f} %)")


if __name__ == "__main__":
    main()
