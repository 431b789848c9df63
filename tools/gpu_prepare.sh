#!/usr/bin/env bash
# Prepares what tools/gpu_release.sh needs beside warp (here, on the CPU machine, before the GPU calls):
#   .gpu/b/base            an older checkout for the bench A/B (REF, default: the previous release commit given)
#   .gpu/b/ngsim_us101     scenario JSON of the first 8 US-101 NGSIM files (the GPU machine has no commonroad-io)
#   .gpu/b/ngsim_lanker    ... and of the first 10 Lankershim files
# Usage: bash tools/gpu_prepare.sh REF   (after bash ../shared/gpu/make_parts.sh; needs the commonroad extra)
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
ref=${1:?usage: bash tools/gpu_prepare.sh REF (the commit to compare the bench against)}
[ -d .gpu/b ] || { echo "run bash ../shared/gpu/make_parts.sh first" >&2; exit 1; }
rm -rf .gpu/b/base .gpu/b/ngsim_us101 .gpu/b/ngsim_lanker
git archive "$ref" --prefix=base/ | tar x -C .gpu/b
python - <<'PY'
from pathlib import Path

from drive_irl.experiments.runs import ngsim_scenarios

src = Path("../shared/data/commonroad/ngsim.tar.xz")
for prefix, name, n in (("USA_US101", "ngsim_us101", 8), ("USA_Lanker", "ngsim_lanker", 10)):
    work = Path(".gpu/tmp") / name
    jsons = ngsim_scenarios(src, prefix, work)[:n]
    out = Path(".gpu/b") / name
    out.mkdir(parents=True, exist_ok=True)
    for j in jsons:
        (out / j.name).write_bytes(j.read_bytes())
    print(f"{out}: {len(jsons)} scenarios")
PY
rm -rf .gpu/tmp
du -sh .gpu/a .gpu/b
