#!/usr/bin/env bash
# The 2026-12-13 A/B of issue 11, end to end on a 2-core CPU: AirDet and A-RPN trained with the heads-only recipe
# (one process and one thread each, side by side), exported, evaluated on the two instance-level novel sets
# (3 shots, 5 support groups, the first 100 test images) and on the demo set. Results: docs/results.md.
#   bash benchmarks/ab_heads.sh [BENCH_DIR] [RUN_DIR]
# BENCH_DIR: a default benchmark (built here if missing: airdet bench build --preset default, ~9 min, apt packages
# in docs/synthetic-benchmark.md). RUN_DIR: outside the repository; a run that is already there is resumed, not restarted.
set -euo pipefail
B=${1:-$HOME/.cache/airdet/synth_default}
R=${2:-$HOME/.cache/airdet/runs}
[ -f "$B/manifest.json" ] || airdet bench build --preset default --out "$B"
mkdir -p "$R"
for m in airdet arpn; do
  resume=""; [ -f "$R/${m}_heads_s0/last_checkpoint" ] && resume="--resume"
  [ -f "$R/${m}_heads_s0/model_final.safetensors" ] || \
    airdet --threads 1 train "configs/synthetic_${m}_lite0_heads.yaml" "data.synthetic=$B" \
      "train.output_dir=$R/${m}_heads_s0" $resume --no-progress > "$R/${m}_train.log" 2>&1 &
done
wait
for m in airdet arpn; do
  (
    airdet export "$R/${m}_heads_s0" "$R/${m}_heads_s0.safetensors" --recipe "configs/synthetic_${m}_lite0_heads.yaml"
    for s in indomain_instance crossdomain_instance; do
      airdet --threads 1 eval --method model --checkpoint "$R/${m}_heads_s0.safetensors" \
        --coco "$B/$s/test/instances.json" --support-coco "$B/$s/supports/instances.json" \
        --shots 3 --groups 5 --max-images 100 --out "$R/eval/$m/$s" > "$R/eval_${m}_$s.log" 2>&1
    done
    airdet --threads 1 demo --checkpoint "$R/${m}_heads_s0.safetensors" --out "$R/demo_$m" > "$R/demo_$m.log" 2>&1
  ) &
done
wait
python benchmarks/module_health.py --presets --checkpoint "$R/airdet_heads_s0.safetensors" "$R/arpn_heads_s0.safetensors" \
  airdet/assets/models/airdet_lite0.safetensors --out "$R/health"
grep -h "all (mean)" "$R"/demo_*.log
