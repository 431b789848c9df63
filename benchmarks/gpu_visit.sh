#!/usr/bin/env bash
# One GPU visit (PYTHONPATH holding warp and the repository): a: CUDA tests, the demo on CUDA (paper scale),
# the benchmark; b: NGSIM US-101 and Lankershim, planted weights; c: closed-loop plan checks with the expert and
# the fallback probe of the urban drive. Results under $OUT.
set -uo pipefail
OUT=${OUT:-out}
mkdir -p "$OUT"
D="python -m drive_irl.cli.main"
part=${1:-all}
if [ "$part" = all ] || [ "$part" = a ]; then
  nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv | tee "$OUT/gpu.txt"
  timeout 150 python -m pytest -q -x tests/test_cuda.py tests/test_trig.py tests/test_planner.py 2>&1 | tail -4 \
    | tee "$OUT/cuda_tests.txt"
  timeout 120 $D demo --device cuda:0 --out "$OUT/demo" 2>&1 | grep -E "IRL|below|above|wrote" | tee "$OUT/demo.txt"
  timeout 200 $D bench --device cuda:0 --out "$OUT/bench_cuda.json" 2>&1 | tail -9
fi
if [ "$part" = all ] || [ "$part" = b ]; then
  timeout 150 $D experiment ngsim --data runs/ngsim_us101 --device cuda:0 --max-files 8 --out "$OUT/ngsim_us101" \
    2>&1 | tail -6 | tee "$OUT/ngsim_us101.txt"
  timeout 150 $D experiment planted --device cuda:0 --out "$OUT/planted" 2>&1 | tail -5 | tee "$OUT/planted.txt"
  [ -d runs/ngsim_lanker ] && timeout 150 $D experiment ngsim --data runs/ngsim_lanker --prefix USA_Lanker \
    --device cuda:0 --max-files 10 --out "$OUT/ngsim_lanker" 2>&1 | tail -6 | tee "$OUT/ngsim_lanker.txt"
fi
if [ "$part" = all ] || [ "$part" = c ]; then  # closed-loop plan checks with the expert at paper scale
  mkdir -p "$OUT/plan"
  for k in straight curvy urban; do
    $D scenario make $k --out "$OUT/plan/$k.json" >/dev/null 2>&1
    timeout 100 $D plan --scenario "$OUT/plan/$k.json" --device cuda:0 --out "$OUT/plan/$k" 2>&1 | tail -1
  done | tee "$OUT/plan_checks.txt"
  timeout 100 python benchmarks/fallback_probe.py "$OUT/plan/urban.json" cuda:0 "$OUT/fallback_probe_urban.json" \
    2>&1 | tail -1
  python -c "import json,sys; json.dump({k: json.load(open(f'$OUT/plan/{k}/metrics.json'))['summary'] for k in \
    ('straight', 'curvy', 'urban')}, open('$OUT/plan_checks.json', 'w'), indent=1)"
  rm -rf "$OUT/plan"
fi
find "$OUT" -name "*.h5" -delete
find "$OUT" -name "checkpoint.npz" -delete
