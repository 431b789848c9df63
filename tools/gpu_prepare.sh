#!/usr/bin/env bash
# Prepares what tools/gpu_release.sh needs beside warp (here, on the CPU machine, before the GPU calls):
#   .gpu/b/base            an older checkout for the bench A/B (REF, when given)
#   .gpu/b/ngsim.tar.xz    scenario JSON of every file of configs/ngsim.toml, with the recorded vehicles (the GPU
#                          machine has no commonroad-io); tools/gpu_release.sh unpacks it into $NGSIM/ngsim
# Usage: bash tools/gpu_prepare.sh [REF]   (after bash ../shared/gpu/make_parts.sh)
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
ref=${1:-}
[ -d .gpu/b ] || { echo "run bash ../shared/gpu/make_parts.sh first" >&2; exit 1; }
rm -rf .gpu/b/base .gpu/b/ngsim_us101 .gpu/b/ngsim_lanker .gpu/b/ngsim .gpu/b/ngsim.tar.xz
[ -n "$ref" ] && git archive "$ref" --prefix=base/ | tar x -C .gpu/b
python - <<'PY'
from pathlib import Path

from drive_irl.config import PlannerConfig, configs_dir
from drive_irl.experiments.dataset import read_manifest, scenarios

m = read_manifest(configs_dir() / "ngsim.toml")
files = sorted({f for loc in m.locations.values() for s in loc.values() for f in s} | {f for c in m.cross.values() for f in c["test"]})
out = scenarios(m, files, Path(".gpu/b/ngsim"), PlannerConfig().horizon_s)
print(f".gpu/b/ngsim: {len(out)} scenarios")
PY
tar cJf .gpu/b/ngsim.tar.xz -C .gpu/b ngsim && rm -rf .gpu/b/ngsim
du -sh .gpu/a .gpu/b
