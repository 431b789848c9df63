#!/usr/bin/env bash
# Everything a release measures on a GPU, in parts (each fits one 10-minute command), results under $OUT:
#   tests  CUDA tests (planner, kernels, CPU/CUDA agreement)
#   bench  drive-irl bench (full sweep, QUICK=1 the quick one; SWEEP=0 skips it); with BASE=<older checkout> first an A/B of the
#          paper-scale cycle, this checkout against BASE, alternating on the same GPU
#   demo   drive-irl demo on CUDA (paper scale)
#   real_us101, real_lanker   the shipped NGSIM manifest (configs/ngsim.toml), one location each (Lankershim with
#          Lankershim -> Peachtree); scenario JSON of its files in $NGSIM/ngsim
#   checks planted weights and closed-loop plan checks (straight, curvy, urban, highway) with the expert
# CONFIG=<planner TOML> runs demo, real_* and styles under it (default: configs/planner.toml).
#   styles drive-irl experiment styles (pairs of synthetic driving styles told apart)
#   small  drive-irl experiment dataset on configs/ngsim_small.toml (2 cycles per car, random seeds 7 and 8)
#   traffic  drive-irl demo --segment traffic (the synthetic highway) and closed-loop plan on it
#   batch  the CUDA tests of batched planning, then the batched cycle and recording at paper scale, also among the
#          vehicles of the synthetic highway (a few minutes; TESTS=0 skips the tests)
#   record where a recording's time goes (tools/record_parts.py: planning, the writer, both), $OUT/record_parts.json;
#          with BASE=<older checkout> also record and evaluate timed against it, alternating
#          (tools/record_ab.py, tools/evaluate_ab.py on US-101's test files), $OUT/record_ab.json, $OUT/evaluate_ab.json
#   ab     this checkout against BASE=<older checkout> (tools/expand_ab.py, alternating, one round): the expansion
#          and the cycle at 4,096 and 65,536 x 64 and the bench's traffic case, policy sets hashed, $OUT/expand_ab.json
#   probe  the vehicles' cost (tools/traffic_probe.py): the bench's traffic case with the kernel of BASE_FILE (or
#          HEAD) and of this checkout, then this checkout's real playback of US-101's training split among its
#          vehicles and without them, $OUT/traffic_probe*.json
#   train  training on the GPU against NumPy on US-101's training files (tools/gpu_train_check.py), $OUT/train_check.json
#   profile  Nsight Compute's profile of one expansion launch at 65,536 x 64 (tools/expand_profile.py), its
#          summary sections in $OUT/expand_ncu.txt (needs ncu on the PATH or in /usr/local/cuda/bin)
#   graph  the paper-scale cycles' in-graph profile (each launch timed within one replay) and what a graph costs
#          before any work (tools/graph_profile.py), block-level sorts against CUB's (tools/tile_sort_probe.py),
#          $OUT/graph_profile.json, $OUT/tile_sort.json
#   kernels  each kernel's device time in an eager cycle at 4,096 and 65,536 states (ncu, tools/cycle_kernels.py),
#          $OUT/cycle_kernels_*.json
#   closed evaluate --closed-loop on US-101's first test file among cars that react (configs/planner.toml with
#          [traffic] agents = "idm"): expert, random_7 and the rewards of WEIGHTS (NAME=FILE, space-separated)
#   e2e    the shipped NGSIM manifest end to end under two weight sets (random_7 and expert: recorded, trained,
#          evaluated, both locations and the cross entry), its wall time in $OUT/e2e_seconds.txt, its output with the
#          seconds elapsed in $OUT/e2e_log.txt (E2E_TIMEOUT: its limit in seconds, default 580)
# Prepare with tools/gpu_prepare.sh (base checkout, NGSIM JSON). Needs PYTHONPATH holding warp (WARP_SITE,
# default /tmp/site) and this checkout. Usage: bash tools/gpu_release.sh PART... (default: all)
set -uo pipefail
OUT=${OUT:-out}
NGSIM=${NGSIM:-runs}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
if [ ! -d "$NGSIM/ngsim" ] && [ -f "$NGSIM/ngsim.tar.xz" ]; then
  mkdir -p /tmp/ngsim_json && tar xJf "$NGSIM/ngsim.tar.xz" -C /tmp/ngsim_json && NGSIM=/tmp/ngsim_json
fi
D="python -m drive_irl.cli.main"
parts=${*:-tests bench demo real_us101 real_lanker checks styles}
CFG=(--config "${CONFIG:-configs/planner.toml}")
log() { tee -a "$OUT/log.txt"; }
for part in $parts; do
  echo "== $part $(date -u +%FT%TZ)" | log
  case $part in
    tests)
      nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader | log
      timeout 400 python -m pytest -q tests/test_cuda.py tests/test_planner.py tests/test_trig.py tests/test_maps.py \
        tests/test_vehicle.py tests/test_traffic.py tests/test_batch.py tests/test_situational.py 2>&1 | tail -3 | log ;;
    batch)  # the short check of batched planning: its CUDA tests, then the batched cycle and recording at paper scale
      [ "${TESTS:-1}" = 1 ] && timeout 200 python -m pytest -q -k cuda tests/test_batch.py tests/test_cuda.py 2>&1 \
        | tail -2 | log
      timeout 300 python - "$OUT/bench_batch_cuda.json" <<'EOF' 2>&1 | log
import json, sys
import warp as wp
from drive_irl.benchmarks.bench import _record_run, _start, bench_batched, bench_record
from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
from drive_irl.planner_warp.warp_init import init_warp
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize
init_warp()
dev = wp.get_device("cuda:0")
sc = make("curvy", 5, length_m=600.0)
theta = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
out = {"device_name": dev.name, "warp_version": wp.config.version}
out["batched_cycle"] = bench_batched(dev, rasterize(sc), sc, theta, sc.demonstrations[0].odometry, _start(sc), 50, print)
out["record"] = bench_record(sc, dev, True, print)
# among other vehicles (the synthetic highway): the host's vehicle inputs join every cycle
hw = make("highway", 5, length_m=800.0)
r = _record_run(hw, Config(PlannerConfig(budget=4096, actions_lon=8, actions_lat=8)), theta, dev, 600, None)
out["record_traffic_batched"] = {k: v for k, v in r.items() if k not in ("digest", "kept")}
print(f"record among {len(hw.vehicles)} vehicles, B = {r['batch']}: {r['cycles_per_s']:.1f} cycles/s")
json.dump(out, open(sys.argv[1], "w"), indent=1)
EOF
      ;;
    small)
      timeout 580 $D experiment dataset --dataset configs/ngsim_small.toml --data "$NGSIM/ngsim" --max-cycles 2 \
        --random-seed 7 --random-seed 8 --device cuda:0 "${CFG[@]}" --out "$OUT/ngsim_small_$(basename "${CFG[1]}" .toml)" \
        2>&1 | tail -14 | log ;;
    traffic)
      timeout 400 $D demo --full --segment traffic --device cuda:0 "${CFG[@]}" --out "$OUT/demo_traffic" 2>&1 \
        | grep -E "IRL|irl_|wrote" | log
      mkdir -p "$OUT/plan"
      $D scenario make highway --out "$OUT/plan/highway.json" >/dev/null 2>&1
      timeout 150 $D plan --scenario "$OUT/plan/highway.json" --device cuda:0 --out "$OUT/plan/highway" 2>&1 \
        | tail -1 | log ;;
    bench)
      if [ -n "${BASE:-}" ]; then  # the paper-scale cycle, this checkout against BASE, alternating, same GPU
        for i in 1 2; do
          (cd "$BASE" && PYTHONPATH="${WARP_SITE:-/tmp/site}:$BASE" timeout 120 python -m cli.main bench --device cuda:0 \
            --sizes 4096x64 --out "$OUT/ab_base_$i.json" >/dev/null 2>&1)
          timeout 120 $D bench --device cuda:0 --sizes 4096x64 --out "$OUT/ab_this_$i.json" >/dev/null 2>&1
        done
        python - "$OUT" <<'EOF' | log
import json, sys
out = sys.argv[1]
cyc = lambda f: next(v for k, v in json.load(open(f))["sizes"][0].items() if k.startswith("cycle_graph"))["median_ms"]
b = [cyc(f"{out}/ab_base_{i}.json") for i in (1, 2)]
t = [cyc(f"{out}/ab_this_{i}.json") for i in (1, 2)]
json.dump({"base_ms": b, "this_ms": t, "ratio": min(t) / min(b)}, open(f"{out}/ab_cycle.json", "w"), indent=1)
print(f"paper-scale cycle (graph) base {b} ms, this {t} ms, best-of ratio {min(t) / min(b):.3f}")
EOF
        mv "$OUT/ab_this_2.json" "$OUT/bench_cuda_paper_scale.json"
        rm -f "$OUT"/ab_base_*.json "$OUT"/ab_this_*.json
      fi
      [ "${SWEEP:-1}" = 1 ] && timeout 300 $D bench --device cuda:0 ${QUICK:+--quick} --out "$OUT/bench_cuda.json" 2>&1 \
        | tail -4 | log
      ;;
    graph)
      timeout 300 python tools/graph_profile.py "$OUT/graph_profile.json" 2>&1 | grep -v "^Module\|^Warp" | tail -40 | log
      timeout 200 python tools/tile_sort_probe.py "$OUT/tile_sort.json" 2>&1 | grep -E "^(cub|u64|i32)" | log ;;
    demo)  # SEGMENTS="straight curvy" runs those segment types only (into demo_straight_curvy)
      seg=(); for k in ${SEGMENTS:-}; do seg+=(--segment "$k"); done
      name=demo${SEGMENTS:+_${SEGMENTS// /_}}
      timeout 540 $D demo --full --device cuda:0 "${CFG[@]}" "${seg[@]}" --out "$OUT/$name" 2>&1 | grep -E "IRL|irl_|wrote" | log ;;
    styles)
      timeout 580 $D experiment styles --device cuda:0 "${CFG[@]}" --out "$OUT/styles" 2>&1 | grep -E "told|drives" | log ;;
    real_us101|real_lanker)  # one location per command (each fits 10 minutes); lanker also runs lanker -> Peachtree
      loc=${part#real_}
      timeout 580 $D experiment dataset --data "$NGSIM/ngsim" --location "$loc" --device cuda:0 "${CFG[@]}" \
        --out "$OUT/ngsim_$loc" 2>&1 | tail -14 | log ;;
    e2e)
      t0=$(date +%s)
      PYTHONUNBUFFERED=1 timeout "${E2E_TIMEOUT:-580}" $D experiment dataset --data "$NGSIM/ngsim" --random-seed 7 --device cuda:0 "${CFG[@]}" \
        --out "$OUT/ngsim_e2e" 2>&1 | while IFS= read -r line; do echo "$(( $(date +%s) - t0 )) s: $line"; done \
        | tee "$OUT/e2e_log.txt" | tail -6 | log
      rc=${PIPESTATUS[0]}
      echo "end to end: $(( $(date +%s) - t0 )) s (exit $rc)" | tee "$OUT/e2e_seconds.txt" | log ;;
    record)
      timeout 120 python tools/record_parts.py cuda:0 2048 256 "$OUT/record_parts.json" 2>&1 | tail -12 | log
      if [ -n "${BASE:-}" ]; then
        timeout 240 python tools/record_ab.py "$OUT/record_ab.json" "$BASE,." 2 2048 256 2>&1 | tail -4 | log
        MAX_CYCLES=6 timeout 240 python tools/evaluate_ab.py "$OUT/evaluate_ab.json" "$BASE,." 2 \
          "$NGSIM"/ngsim/USA_US101-1[1-6]_1_T-1.json 2>&1 | tail -4 | log
      fi
      ;;
    ab)
      timeout 500 python tools/expand_ab.py "$OUT/expand_ab.json" "${BASE:?BASE=<older checkout>},." 1 2>&1 | tail -4 | log ;;
    probe)
      timeout 280 python tools/traffic_probe.py "$OUT/traffic_probe.json" head 2>&1 | tail -1 | log
      SPLIT="$NGSIM/ngsim:us101/train" SPLIT_ZERO=1 timeout 400 python tools/traffic_probe.py \
        "$OUT/traffic_probe_this.json" this 2>&1 | tail -1 | log ;;
    profile)
      NCU=$(command -v ncu || echo /usr/local/cuda/bin/ncu)
      python tools/expand_profile.py >/dev/null 2>&1  # compile first, outside the profiler
      timeout 300 "$NCU" --kernel-name regex:expand --launch-skip 14 --launch-count 1 --section SpeedOfLight \
        --section Occupancy --section LaunchStats --section WarpStateStats --section ComputeWorkloadAnalysis \
        python tools/expand_profile.py > "$OUT/expand_ncu.txt" 2>&1
      grep -E "Duration|Registers Per|Achieved Occupancy|Executed Ipc A" "$OUT/expand_ncu.txt" | log ;;
    kernels)  # each kernel's device time in an eager cycle (Nsight Compute's duration), 4,096 and 65,536 states
      NCU=$(command -v ncu || echo /usr/local/cuda/bin/ncu)
      for n in 4096 65536; do
        STATES=$n python tools/expand_profile.py >/dev/null 2>&1
        STATES=$n timeout 250 "$NCU" --csv --metrics gpu__time_duration.sum python tools/expand_profile.py \
          > "$OUT/cycle_ncu_$n.csv" 2>&1
        python tools/cycle_kernels.py "$OUT/cycle_ncu_$n.csv" "$OUT/cycle_kernels_$n.json" | head -14 | log
      done ;;
    closed)
      python -c "import sys; s = open('configs/planner.toml').read(); open(sys.argv[1], 'w').write(s.replace('[traffic]', \
        '[traffic]\nagents = \"idm\"', 1))" "$OUT/planner_idm.toml"
      w=(--weights expert --weights random_7); for x in ${WEIGHTS:-}; do w+=(--weights "$x"); done
      timeout 500 $D evaluate --closed-loop --device cuda:0 --scenario "$NGSIM/ngsim/USA_US101-11_1_T-1.json" \
        --config "$OUT/planner_idm.toml" "${w[@]}" --out "$OUT/closed_us101" 2>&1 | tail -5 | log ;;
    train)  # training's likelihood sums on the GPU against NumPy, on US-101's training files
      timeout 300 python tools/gpu_train_check.py "$NGSIM/ngsim" "$OUT/train_check.json" 2>&1 | tail -4 | log ;;
    checks)  # PLANTED=0 skips the planted weights (the plan checks alone take about a minute)
      [ "${PLANTED:-1}" = 1 ] && timeout 400 $D experiment planted --device cuda:0 --out "$OUT/planted" 2>&1 | tail -4 | log
      mkdir -p "$OUT/plan"
      for k in straight curvy urban highway; do
        $D scenario make $k --out "$OUT/plan/$k.json" >/dev/null 2>&1
        timeout 100 $D plan --scenario "$OUT/plan/$k.json" --device cuda:0 --out "$OUT/plan/$k" 2>&1 | tail -1 | log
      done
      python -c "import json; json.dump({k: json.load(open(f'$OUT/plan/{k}/metrics.json'))['summary'] for k in \
        ('straight', 'curvy', 'urban', 'highway')}, open('$OUT/plan_checks.json', 'w'), indent=1)" ;;
    *) echo "unknown part $part (tests bench demo real_us101 real_lanker checks styles small traffic batch ab probe train profile closed e2e)" >&2
       exit 2 ;;
  esac
done
# What comes back: the log, the JSON results (summaries, bench) in one archive; no buffers or checkpoints.
(cd "$OUT" && find . -name "summary.json" -o -name "metrics.json" -o -name "*.csv" -o -name "report.md" \
  -o -name "bench_cuda*.json" -o -name "expand_ncu.txt" -o -name "ab_cycle.json" -o -name "expand_ab.json" -o -name "e2e_seconds.txt" -o -name "train_check.json" -o -name "plan_checks.json" -o -name "weights*.toml" -o -name "model_*.toml" \
  | tar czf results.tar.gz -T - 2>/dev/null)
find "$OUT" -mindepth 1 -maxdepth 1 -type d -exec rm -rf {} +
