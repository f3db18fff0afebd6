#!/usr/bin/env bash
# The paper's module ablation at equal budget over one feature cache (issue 11): A-RPN, +PRE, +PRE+GLR,
# +PRE+GLR+SCS (= AirDet), the cached recipe, one seed, N episodes each, two runs side by side (one thread each);
# then each exported and evaluated like the A/B (benchmarks/ab_cached_eval.sh's protocol).
#   bash benchmarks/ablation_cached.sh [BENCH_DIR] [RUN_DIR] [MAX_ITER] [MAX_IMAGES]
# Runs with a checkpoint are resumed; finished ones are skipped. The rows must each be >= the row before.
# A new machine rebuilds the benchmark, its validation split and the feature cache (the first run builds the cache
# with 2 processes; its twin waits on the cache's build lock, then verifies and reuses it). ENGINE=onnxruntime
# evaluates through the ONNX Runtime engine (same detections as torch within 1e-3 in score).
set -euo pipefail
B=${1:-$HOME/.cache/airdet/synth_default_val}
R=${2:-$HOME/.cache/airdet/runs/ablation}
N=${3:-3000}
I=${4:-100}
E=${ENGINE:-torch}
[ -f "$B/manifest.json" ] || airdet bench build --preset default --out "$B" --no-progress
[ -f "$B/val_splits.json" ] || airdet bench validation --bench "$B"
mkdir -p "$R"
declare -A ROWS=(
  [arpn]="model.scs=false model.glr=false model.pre=false"
  [pre]="model.scs=false model.glr=false model.pre=true"
  [pre_glr]="model.scs=false model.glr=true model.pre=true"
  [pre_glr_scs]="model.scs=true model.glr=true model.pre=true"
)
run() {  # $1 = row name
  local out="$R/$1" resume=""
  [ -f "$out/last_checkpoint" ] && resume="--resume"
  if [ ! -f "$out/model_final.safetensors" ]; then
    # shellcheck disable=SC2086
    airdet --threads 1 train configs/synthetic_airdet_lite0_cached.yaml "data.synthetic=$B" "train.output_dir=$out" \
      "train.max_iter=$N" ${ROWS[$1]} $resume --no-progress >> "$R/$1.log" 2>&1
  fi
  [ -f "$R/$1.safetensors" ] || airdet export "$out" "$R/$1.safetensors"
  for s in indomain_instance crossdomain_instance; do
    [ -f "$R/eval/$1/$s/report.json" ] || airdet --threads 1 eval --method model --engine "$E" --checkpoint "$R/$1.safetensors" \
      --coco "$B/$s/test/instances.json" --support-coco "$B/$s/supports/instances.json" --shots 3 --groups 5 \
      --max-images "$I" --out "$R/eval/$1/$s" > "$R/eval_$1_$s.log" 2>&1
  done
}
{ run pre_glr_scs; run arpn; } &
{ run pre; run pre_glr; } &  # (one of the two builds the cache; the other waits on its build lock)
wait
python benchmarks/ab_summary.py --baseline arpn --eval arpn="$R/eval/arpn" pre="$R/eval/pre" \
  pre_glr="$R/eval/pre_glr" pre_glr_scs="$R/eval/pre_glr_scs" \
  --runs arpn="$R/arpn" pre="$R/pre" pre_glr="$R/pre_glr" pre_glr_scs="$R/pre_glr_scs"
