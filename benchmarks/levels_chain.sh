#!/usr/bin/env bash
# The shipped airdet_lite0's training chain for one model and seed (issue 28's A/B with the new levels), one thread,
# resumable stage by stage: each stage is skipped when its model_final exists and resumed from its last checkpoint
# when one is there, so the chain survives a session's end.
#   1. base:      configs/synthetic_${MODEL}_lite0_cached.yaml, 15,000 heads-only episodes from ImageNet
#   2. small:     configs/synthetic_${MODEL}_lite0_small.yaml, 5,000 episodes with the stride-8 level and P4 pooling
#   3. continued: the same file, 3,000 episodes at half the rate (what configs/synthetic_airdet_lite0_background.yaml
#                 is with data.cache_empty_scenes=0 model.head.empty_query_rois=1: the shipped model's last stage)
# The chain's model is RUNS/${MODEL}_s${SEED}/continued/model_final.safetensors.
#   OMP_NUM_THREADS=1 nice -n 19 bash benchmarks/levels_chain.sh MODEL(airdet|arpn) SEED [BENCH] [RUNS]
set -euo pipefail
M=$1
S=$2
B=${3:-$HOME/.cache/airdet/synth_default_val}
R=${4:-$HOME/.cache/airdet/runs/levels}/${M}_s$S
mkdir -p "$R"
stage() {  # $1 = name, $2 = config, $3 = initial weights or "", rest = overrides
  local name=$1 cfg=$2 init=$3 out="$R/$1" extra=()
  shift 3
  [ -f "$out/model_final.safetensors" ] && return 0
  [ -f "$out/last_checkpoint" ] && extra+=(--resume)
  [ -n "$init" ] && extra+=(--init-weights "$init")
  echo "$(date -u +%FT%TZ) $M seed $S: stage $name" >> "$R/chain.log"
  airdet --threads 1 train "$cfg" "data.synthetic=$B" "train.output_dir=$out" "train.seed=$S" --no-progress \
    "$@" "${extra[@]}" >> "$R/$name.log" 2>&1
}
stage base "configs/synthetic_${M}_lite0_cached.yaml" ""
stage small "configs/synthetic_${M}_lite0_small.yaml" "$R/base/model_final.safetensors"
stage continued "configs/synthetic_${M}_lite0_small.yaml" "$R/small/model_final.safetensors" \
  train.max_iter=3000 train.lr=0.001 train.warmup_iters=100 "train.step_fractions=[0.7]" "train.init_new_modules=[]"
echo "$(date -u +%FT%TZ) $M seed $S: done, $R/continued/model_final.safetensors" >> "$R/chain.log"
