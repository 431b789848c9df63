"""Where a recording's time goes (host and device), on a dataset split: the split recorded twice under one weight
set, the second time with the first's inputs cached (as a re-recording during training), each under cProfile (the
main thread: the buffer writer's thread shows only as waits), the top entries by own time written to OUT.txt.
Usage: python tools/record_profile_split.py DATA_DIR LOCATION/SPLIT DEVICE OUT.txt [MANIFEST]"""

import cProfile
import io
import pstats
import sys
import time
from pathlib import Path

from drive_irl.config import configs_dir, load_config, random_weights
from drive_irl.experiments.dataset import read_manifest, scenarios
from drive_irl.irl.record import InputCache, record
from drive_irl.world.scenario import read_scenario

data, split, device, out = sys.argv[1:5]
manifest = sys.argv[5] if len(sys.argv) > 5 else configs_dir() / "ngsim.toml"
cfg = load_config(configs_dir() / ("planner.toml" if device.startswith("cuda") else "demo.toml"))
m = read_manifest(manifest, data)
loc, part = split.split("/")
files = scenarios(m, m.locations[loc][part], Path("/tmp/record_profile"), cfg.planner.horizon_s)
scs = [read_scenario(p) for p in files]
jobs = [(s, None) for s in scs if s.demonstrations]
w = random_weights(7, cfg.features.set)
inputs = InputCache()
text = io.StringIO()
for name in ("first", "cached"):
    pr = cProfile.Profile()
    t0 = time.perf_counter()
    pr.enable()
    st = record(jobs, cfg, w, f"/tmp/record_profile_{name}.h5", device, overwrite=True, inputs=inputs)
    pr.disable()
    dt = time.perf_counter() - t0
    line = f"{name}: {st.cycles} cycles in {dt:.1f} s, {st.cycles / dt:.0f} cycles/s"
    print(line, flush=True)
    text.write(f"== {line}\n")
    pstats.Stats(pr, stream=text).sort_stats("tottime").print_stats(30)
Path(out).write_text(text.getvalue())
