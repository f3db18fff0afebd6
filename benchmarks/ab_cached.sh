#!/usr/bin/env bash
# Issue 11 (2026-12-13): AirDet and A-RPN trained heads-only over one feature cache (configs/*_cached.yaml), one
# process and one thread each, side by side, then exported; benchmarks/ab_cached_eval.sh evaluates them.
# docs/results.md.
#   bash benchmarks/ab_cached.sh [BENCH_DIR] [RUN_DIR] [SEED] [MAX_ITER]
# BENCH_DIR: a default benchmark with its validation split (airdet bench build --preset default; airdet bench
# validation). RUN_DIR: outside the repository. The chain survives a lost machine: the cache is rebuilt (or its
# missing shards are) from its manifest's spec, and a run with a checkpoint is resumed, not restarted.
set -euo pipefail
B=${1:-$HOME/.cache/airdet/synth_default_val}
R=${2:-$HOME/.cache/airdet/runs/cached}
S=${3:-0}
N=${4:-15000}
[ -f "$B/manifest.json" ] || airdet bench build --preset default --out "$B"
[ -f "$B/val_splits.json" ] || airdet bench validation --bench "$B"
mkdir -p "$R"
train() {  # $1 = airdet | arpn
  local out="$R/$1_s$S" resume=""
  [ -f "$out/last_checkpoint" ] && resume="--resume"
  [ -f "$out/model_final.safetensors" ] || airdet --threads 1 train "configs/synthetic_$1_lite0_cached.yaml" \
    "data.synthetic=$B" "train.output_dir=$out" "train.seed=$S" "train.max_iter=$N" $resume --no-progress \
    >> "$R/$1_s$S.log" 2>&1
}
# whichever run takes the cache's build lock first builds it (2 processes); the twin waits on the lock, then
# verifies and reuses it
train airdet &
first=$!
train arpn
wait $first
for m in airdet arpn; do  # (benchmarks/ab_cached_eval.sh may have exported it already)
  # --recipe certifies the committed recipe, 15,000 iterations; a run of another length is exported without it
  recipe=(--recipe "configs/synthetic_${m}_lite0_cached.yaml")
  [ "$N" = 15000 ] || recipe=()
  [ -f "$R/${m}_s$S.safetensors" ] || airdet export "$R/${m}_s$S" "$R/${m}_s$S.safetensors" "${recipe[@]}"
done
# then, one per core: bash benchmarks/ab_cached_eval.sh airdet demo val indomain_instance crossdomain_instance
#                     bash benchmarks/ab_cached_eval.sh arpn demo indomain_instance crossdomain_instance
