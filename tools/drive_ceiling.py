"""How far can any linear reward go in test drives? A direct search over the 12 weights with closed-loop
playback as the objective (the quantity the published test-drive figures are about), not the buffers' in-set ceiling.

A (1+1) evolution strategy in log-weight space starts from each given weights file, perturbs a random half of
the weights by a log-normal factor (sigma 1, shrinking when it stalls) and keeps a candidate when its mean
optimal-policy distance on the demo's *training* segment (every second cycle) is lower. The best weights of
every start are then driven on the *test* segment with every cycle, next to the starts themselves.

Usage: python tools/drive_ceiling.py KIND DEVICE OUT.json EVALS WEIGHTS.toml...
(KIND: straight or curvy; the demo's segments and planner: configs/planner.toml on CUDA, configs/demo.toml on the
CPU.)"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from drive_irl.config import configs_dir, load_config, load_driver_style, load_weights
from drive_irl.experiments.runs import DemoSettings, segments
from drive_irl.irl.record import Playback, playback_plan
from drive_irl.layout import FEATURE_NAMES


def drive(pb_plan, cfg, theta: np.ndarray) -> float:
    """Mean optimal-policy distance (time-averaged, m) over the planned cycles."""
    out = []
    for pb, d, times in pb_plan:
        for c, t in enumerate(times):
            ps, _ = pb.cycle(d, float(t), c, theta, trajectories=False)
            if ps.n:
                out.append(float(ps.distance[ps.selected]) / cfg.planner.horizon_s)
    return float(np.mean(out))


def prepared(sc, cfg, device, stride, max_cycles):
    pb = Playback(sc, cfg, device)
    plan, _ = playback_plan([(sc, None)], cfg, stride, max_cycles)
    return [(pb, d, t) for _, d, t in plan]


def main() -> None:
    kind, device, out, evals = sys.argv[1], sys.argv[2], Path(sys.argv[3]), int(sys.argv[4])
    starts = {Path(p).stem: load_weights(Path(p)).as_array().astype(np.float64) for p in sys.argv[5:]}
    cfg = load_config(configs_dir() / ("planner.toml" if device.startswith("cuda") else "demo.toml"))
    st = DemoSettings()
    style = load_driver_style(configs_dir() / "drivers" / "calm.toml")
    train_sc, test_sc = segments(st, (style,))[kind]
    train = prepared(train_sc, cfg, device, 2, st.max_cycles // 2)  # the training cycles, every second one
    test = prepared(test_sc, cfg, device, 1, st.eval_cycles)
    rng = np.random.default_rng(11)
    res = {"kind": kind, "device": device, "evals_per_start": evals, "starts": {}}
    t_wall = time.perf_counter()
    for name, th0 in starts.items():
        best, f_best = th0.copy(), drive(train, cfg, th0)
        f0, sigma, stall = f_best, 1.0, 0
        for i in range(evals):
            th = best.copy()
            mask = rng.random(len(th)) < 0.5
            th[mask] *= np.exp(sigma * rng.standard_normal(mask.sum()))
            th[mask & (th == 0)] = rng.choice([0.0, 0.01, 0.1, 1.0], size=(mask & (th == 0)).sum())
            f = drive(train, cfg, th)
            if f < f_best:
                best, f_best, stall = th, f, 0
            else:
                stall += 1
                if stall >= 15:
                    sigma, stall = max(sigma * 0.5, 0.05), 0
            if (i + 1) % 10 == 0:
                print(
                    f"{kind} {name}: {i + 1}/{evals} evaluations, training-segment distance {f0:.3f} -> "
                    f"{f_best:.3f} m (sigma {sigma:.2f}, {time.perf_counter() - t_wall:.0f} s)",
                    flush=True,
                )
        res["starts"][name] = {
            "train_distance_start": f0,
            "train_distance_best": f_best,
            "test_distance_start": drive(test, cfg, th0),
            "test_distance_best": drive(test, cfg, best),
            "best_weights": dict(zip(FEATURE_NAMES, map(float, best), strict=True)),
        }
        print(json.dumps({k: v for k, v in res["starts"][name].items() if k != "best_weights"}), flush=True)
        out.write_text(json.dumps(res, indent=1))
    res["seconds"] = time.perf_counter() - t_wall
    out.write_text(json.dumps(res, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
