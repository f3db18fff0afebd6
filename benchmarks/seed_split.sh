#!/usr/bin/env bash
# Issue 11: what makes AirDet's training-seed spread ~5x A-RPN's, its initial weights or its episode stream?
# AirDet's cached recipe at N episodes with the two seeds crossed: (init 0, data 1) and (init 1, data 0), one
# thread each, side by side; with the diagonal (init 0, data 0) = benchmarks/ablation_cached.sh's pre_glr_scs and
# (init 1, data 1) = benchmarks/ab_cached.sh's airdet_s1 at the same N, all four are evaluated alike (3 shots,
# 5 support groups, MAX_IMAGES test images). The model seed is train.seed, the episode stream's train.data_seed.
#   bash benchmarks/seed_split.sh [BENCH_DIR] [RUN_DIR] [MAX_ITER] [MAX_IMAGES]   (env: ENGINE)
# Then: python benchmarks/ab_summary.py --eval i0d0=... i0d1=RUN_DIR/eval/i0d1 i1d0=RUN_DIR/eval/i1d0 i1d1=...
set -euo pipefail
B=${1:-$HOME/.cache/airdet/synth_default_val}
R=${2:-$HOME/.cache/airdet/runs/seed_split}
N=${3:-3000}
I=${4:-100}
E=${ENGINE:-torch}
[ -f "$B/manifest.json" ] || airdet bench build --preset default --out "$B" --no-progress
[ -f "$B/val_splits.json" ] || airdet bench validation --bench "$B"
mkdir -p "$R"
run() {  # $1 = name, $2 = train.seed, $3 = train.data_seed
  local out="$R/$1" resume=""
  [ -f "$out/last_checkpoint" ] && resume="--resume"
  # shellcheck disable=SC2086
  [ -f "$out/model_final.safetensors" ] || airdet --threads 1 train configs/synthetic_airdet_lite0_cached.yaml \
    "data.synthetic=$B" "train.output_dir=$out" "train.max_iter=$N" "train.seed=$2" "train.data_seed=$3" \
    $resume --no-progress >> "$R/$1.log" 2>&1
  [ -f "$R/$1.safetensors" ] || airdet export "$out" "$R/$1.safetensors"
  for s in indomain_instance crossdomain_instance; do
    [ -f "$R/eval/$1/$s/report.json" ] || airdet --threads 1 eval --method model --engine "$E" \
      --checkpoint "$R/$1.safetensors" --coco "$B/$s/test/instances.json" \
      --support-coco "$B/$s/supports/instances.json" --shots 3 --groups 5 --max-images "$I" \
      --out "$R/eval/$1/$s" > "$R/eval_$1_$s.log" 2>&1
  done
}
run i0d1 0 1 &   # (one of the two builds the cache if it is missing; the other waits on its build lock)
run i1d0 1 0 &
wait
python benchmarks/ab_summary.py --eval i0d1="$R/eval/i0d1" i1d0="$R/eval/i1d0" --runs i0d1="$R/i0d1" i1d0="$R/i1d0"
