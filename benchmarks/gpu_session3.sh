#!/usr/bin/env bash
# One GPU visit (PYTHONPATH holding warp and the repository), most important first so that a visit cut short
# still brings back the first results: CUDA tests, the benchmark sweep, the per-operation profile, the demo on
# CUDA, train with threads, an nsys kernel summary where nsys exists.
set -uo pipefail
OUT=${OUT:-out}
mkdir -p "$OUT"
D="python -m drive_irl.cli.main"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv | tee "$OUT/gpu.txt"
timeout 150 python -m pytest -q -x tests/test_cuda.py tests/test_trig.py tests/test_planner.py 2>&1 | tail -4 \
  | tee "$OUT/cuda_tests.txt"
timeout 180 $D bench --device cuda:0 --out "$OUT/bench_cuda.json" 2>&1 | tail -9
timeout 60 python benchmarks/profile_ops.py --sizes 4096x64,1024x16 --out "$OUT/ops.json" 2>&1 | tail -3
timeout 120 $D demo --device cuda:0 --out "$OUT/demo" 2>&1 | grep -E "IRL|lower|higher|wrote" | tee "$OUT/demo.txt"
find "$OUT" -name "*.h5" -delete
[ -d "$OUT/demo" ] && (cd "$OUT" && tar czf demo.tgz demo && rm -rf demo)
for t in 1 8; do DRIVE_IRL_THREADS=$t timeout 30 python -c \
  "from drive_irl.benchmarks.bench import bench_train; bench_train(False, print)"; done 2>&1 | tee "$OUT/train_threads.txt"
if command -v nsys >/dev/null; then
  timeout 60 nsys profile -o "$OUT/ops" --force-overwrite true python benchmarks/profile_ops.py --sizes 4096x64 \
    --out /tmp/o.json >/dev/null 2>&1
  nsys stats -r cuda_gpu_kern_sum "$OUT/ops.nsys-rep" 2>/dev/null | head -40 > "$OUT/nsys_kernels.txt"
  rm -f "$OUT"/ops.nsys-rep "$OUT"/ops.sqlite
else
  echo "no nsys on this machine" > "$OUT/nsys_kernels.txt"
fi
