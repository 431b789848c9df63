#!/usr/bin/env bash
# One GPU visit of a session, in two commands on the warm machine (PYTHONPATH holding warp and the repository):
#   bash benchmarks/gpu_session3.sh a : CUDA tests, per-operation profile, the benchmark sweep (+ nsys if present)
#   bash benchmarks/gpu_session3.sh b : the demo on CUDA, planted weights, NGSIM US-101
set -uo pipefail
OUT=${OUT:-out}
mkdir -p "$OUT"
D="python -m cli.main"
if [ "${1:-a}" = a ]; then
  nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv | tee "$OUT/gpu.txt"
  timeout 200 python -m pytest -q tests/test_cuda.py tests/test_trig.py tests/test_maps.py tests/test_vehicle.py \
    tests/test_planner.py 2>&1 | tail -4 | tee "$OUT/cuda_tests.txt"
  timeout 120 python benchmarks/profile_ops.py --out "$OUT/ops.json" 2>&1 | tail -4
  timeout 240 $D bench --device cuda:0 --out "$OUT/bench_cuda.json" 2>&1 | tail -9
  for t in 1 4 8; do DRIVE_IRL_THREADS=$t python -c "from planner_warp.bench import bench_train; bench_train(False, print)"; done \
    2>&1 | tee "$OUT/train_threads.txt"
  if command -v nsys >/dev/null; then
    timeout 120 nsys profile -o "$OUT/ops" --force-overwrite true python benchmarks/profile_ops.py --sizes 4096x64 \
      --out /tmp/o.json >/dev/null 2>&1
    nsys stats -r cuda_gpu_kern_sum "$OUT/ops.nsys-rep" 2>/dev/null | head -40 > "$OUT/nsys_kernels.txt"
    rm -f "$OUT"/ops.nsys-rep "$OUT"/ops.sqlite
  else
    echo "no nsys on this machine" > "$OUT/nsys_kernels.txt"
  fi
else
  timeout 200 $D demo --device cuda:0 --out "$OUT/demo" 2>&1 | grep -E "below|wrote|IRL"
  timeout 150 $D experiment planted --device cuda:0 --out "$OUT/planted" 2>&1 | tail -4
  timeout 150 $D experiment ngsim --data runs/ngsim_us101 --device cuda:0 --max-files 8 --out "$OUT/ngsim_us101" \
    2>&1 | tail -5
  find "$OUT" -name "*.h5" -delete
  (cd "$OUT" && tar czf results.tgz demo planted ngsim_us101 && rm -rf demo planted ngsim_us101)
fi
