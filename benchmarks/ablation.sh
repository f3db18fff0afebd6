#!/usr/bin/env bash
# The paper's module ablation at equal budget over one feature cache: A-RPN, +PRE, +PRE+GLR,
# +PRE+GLR+SCS (= AirDet), the cached recipe, one seed, N episodes each, two runs side by side (one thread each);
# then each exported and evaluated on both instance sets (3 shots, 5 support groups, the first MAX_IMAGES test
# images) and tabled against A-RPN (benchmarks/ab_summary.py).
#   bash benchmarks/ablation.sh [BENCH_DIR] [RUN_DIR] [MAX_ITER (3000)] [MAX_IMAGES (100)]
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

# train_cached NAME OVERRIDE...: train (or resume, or skip when finished) R/NAME, then export it to R/NAME.safetensors.
# A new cache is built by whichever run takes its build lock first; the others wait on the lock.
train_cached() {
  local name=$1 out="$R/$1" resume=()
  shift
  [ -f "$out/last_checkpoint" ] && resume=(--resume)
  [ -f "$out/model_final.safetensors" ] || airdet --threads 1 train configs/synthetic_airdet_lite0_cached.yaml \
    "data.synthetic=$B" "train.output_dir=$out" "train.max_iter=$N" "$@" "${resume[@]}" --no-progress \
    >> "$R/$name.log" 2>&1
  [ -f "$R/$name.safetensors" ] || airdet export "$out" "$R/$name.safetensors"
}

# eval_instance_sets NAME: both instance sets, 3 shots, 5 support groups, the first I images -> R/eval/NAME/SET.
eval_instance_sets() {
  local s
  for s in indomain_instance crossdomain_instance; do
    [ -f "$R/eval/$1/$s/report.json" ] || airdet --threads 1 eval --method model --engine "$E" \
      --checkpoint "$R/$1.safetensors" --coco "$B/$s/test/instances.json" \
      --support-coco "$B/$s/supports/instances.json" --shots 3 --groups 5 --max-images "$I" \
      --out "$R/eval/$1/$s" > "$R/eval_$1_$s.log" 2>&1
  done
}
declare -A ROWS=(
  [arpn]="model.scs=false model.glr=false model.pre=false"
  [pre]="model.scs=false model.glr=false model.pre=true"
  [pre_glr]="model.scs=false model.glr=true model.pre=true"
  [pre_glr_scs]="model.scs=true model.glr=true model.pre=true"
)
# shellcheck disable=SC2086
run() { train_cached "$1" ${ROWS[$1]}; eval_instance_sets "$1"; }
{ run pre_glr_scs; run arpn; } &
{ run pre; run pre_glr; } &
wait
python benchmarks/ab_summary.py --baseline arpn --eval arpn="$R/eval/arpn" pre="$R/eval/pre" \
  pre_glr="$R/eval/pre_glr" pre_glr_scs="$R/eval/pre_glr_scs" \
  --runs arpn="$R/arpn" pre="$R/pre" pre_glr="$R/pre_glr" pre_glr_scs="$R/pre_glr_scs"
