"""Training on the GPU against NumPy on the host, on a real training split (tools/gpu_release.sh train):
US-101's training files recorded at paper scale under random_7, then one training run (one prior strength, no
re-recording) with the likelihood's sums in NumPy and on the GPU (wall times, epochs, the weights' difference),
and the experiments' default training on the GPU (prior search, re-recording).
Usage: python tools/gpu_train_check.py NGSIM_JSON_DIR OUT.json"""

import json
import sys
import time
from pathlib import Path

import numpy as np

from drive_irl.config import TrainConfig, configs_dir, load_config, random_weights
from drive_irl.experiments.dataset import read_manifest, scenarios
from drive_irl.irl.buffer import read_buffer
from drive_irl.irl.record import record, rerecorder
from drive_irl.irl.train import train
from drive_irl.world.scenario import read_scenario

cfg = load_config(configs_dir() / "planner.toml")
m = read_manifest(configs_dir() / "ngsim.toml", sys.argv[1])
files = m.locations["us101"]["train"]
scs = [read_scenario(p) for p in scenarios(m, files, Path("/tmp/gpu_train_check"), cfg.planner.horizon_s)]
scs = [s for s in scs if s.demonstrations]
w = random_weights(7, cfg.features.set)
t0 = time.perf_counter()
st = record([(s, None) for s in scs], cfg, w, "/tmp/gpu_train_check.h5", "cuda:0", overwrite=True)
out = {"record_cycles": st.cycles, "record_s": round(time.perf_counter() - t0, 2)}
b = read_buffer("/tmp/gpu_train_check.h5")
tc = TrainConfig(rerecord_every=0, l2_search=False)
runs = {}
for device in ("cuda:0", "cpu", "cuda:0"):
    t0 = time.perf_counter()
    res = train([b], w, tc, device=device)
    runs.setdefault(device, []).append((time.perf_counter() - t0, res))
for device, rs in runs.items():
    out[device] = {"seconds": [round(t, 2) for t, _ in rs], "epochs": len(rs[0][1].history) - 1}
    print(f"train on {device}: {out[device]['seconds']} s, {out[device]['epochs']} epochs", flush=True)
g, h = runs["cuda:0"][0][1].weights.as_array(), runs["cpu"][0][1].weights.as_array()
out["weights_max_rel_diff"] = float(np.max(np.abs(g - h)) / max(np.max(np.abs(h)), 1e-12))
out["gpu_runs_identical"] = bool(np.array_equal(g, runs["cuda:0"][1][1].weights.as_array()))
# the default training of the experiments (prior search, then re-recording every 15 epochs), on the GPU
rerec = rerecorder([(s, None) for s in scs], cfg, Path("/tmp/gpu_train_check_rerecorded.h5"), "cuda:0")
t0 = time.perf_counter()
res = train([b], w, TrainConfig(), rerecord=rerec, device="cuda:0")
out["default_train_cuda"] = {
    "seconds": round(time.perf_counter() - t0, 2),
    "epochs": len(res.history) - 1,
    "rerecords": res.rerecords,
    "prior_search": res.prior_search,
}
print(json.dumps(out), flush=True)
json.dump(out, open(sys.argv[2], "w"), indent=1)
