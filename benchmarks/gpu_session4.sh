#!/usr/bin/env bash
# Second GPU visit of the session (PYTHONPATH holding warp and the repository): CUDA tests, the benchmark sweep,
# the per-operation profile, the demo, planted weights and NGSIM US-101 on CUDA (most important first).
set -uo pipefail
OUT=${OUT:-out}
mkdir -p "$OUT"
D="python -m cli.main"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv | tee "$OUT/gpu.txt"
timeout 100 python -m pytest -q -x tests/test_cuda.py tests/test_trig.py tests/test_planner.py 2>&1 | tail -3 \
  | tee "$OUT/cuda_tests.txt"
timeout 120 $D bench --device cuda:0 --out "$OUT/bench_cuda.json" 2>&1 | tail -9
timeout 40 python benchmarks/profile_ops.py --sizes 4096x64 --out "$OUT/ops.json" 2>&1 | tail -2
timeout 80 $D demo --device cuda:0 --out "$OUT/demo" 2>&1 | grep -E "wrote" | tee "$OUT/demo.txt"
timeout 90 $D experiment planted --device cuda:0 --out "$OUT/planted" 2>&1 | tail -3
timeout 120 $D experiment ngsim --data runs/ngsim_us101 --device cuda:0 --max-files 8 --out "$OUT/ngsim_us101" \
  2>&1 | tail -4
find "$OUT" -name "*.h5" -delete
(cd "$OUT" && tar czf results.tgz demo planted ngsim_us101 2>/dev/null; rm -rf demo planted ngsim_us101)
