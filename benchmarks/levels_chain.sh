#!/usr/bin/env bash
# The shipped airdet_lite0's training chain for one model and seed (issue 28's A/B with the new levels), one thread,
# resumable stage by stage: each stage is skipped when its model_final exists and resumed from its last checkpoint
# when one is there, so the chain survives a session's end.
#   1. base:      configs/synthetic_${MODEL}_lite0_cached.yaml, 15,000 heads-only episodes from ImageNet
#   2. small:     configs/synthetic_${MODEL}_lite0_small.yaml, 5,000 episodes with the stride-8 level and P4 pooling
#   3. res4:      configs/synthetic_${MODEL}_lite0_res4.yaml, 3,000 episodes with res4 trained over a res3 cache
#                 (the shipped model's last stage since 2026-12-21)
#   3'. continued (with CONTINUED=1, beside res4): the small file again, 3,000 episodes at half the rate (the last
#                 stage before 2026-12-21, res4 frozen: configs/synthetic_airdet_lite0_background.yaml with
#                 data.cache_empty_scenes=0 model.head.empty_query_rois=1)
# The chain's model is RUNS/${MODEL}_s${SEED}/res4/model_final.safetensors.
# PREBUILD=1 builds the res4 stage's res3 cache at the start, beside the base stage (a second core): stem..res3 stay
# ImageNet's through a chain from ImageNet, so the cache keyed then is the one the res4 stage asks for (`airdet train
# --prepare-only`; where the key differs, the res4 stage builds its own as without PREBUILD).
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
  airdet --threads 1 train "$cfg" "data.synthetic=$B" "train.output_dir=$out" "train.seed=$S" "$@" --no-progress \
    "${extra[@]}" >> "$R/$name.log" 2>&1
}
if [ "${PREBUILD:-0}" = 1 ] && [ ! -f "$R/res4/model_final.safetensors" ]; then
  airdet --threads 1 train "configs/synthetic_${M}_lite0_res4.yaml" "data.synthetic=$B" data.cache_workers=1 \
    --prepare-only --no-progress >> "$R/prebuild.log" 2>&1 &
fi
stage base "configs/synthetic_${M}_lite0_cached.yaml" ""
stage small "configs/synthetic_${M}_lite0_small.yaml" "$R/base/model_final.safetensors"
stage res4 "configs/synthetic_${M}_lite0_res4.yaml" "$R/small/model_final.safetensors" data.cache_workers=1
if [ "${CONTINUED:-0}" = 1 ]; then
  stage continued "configs/synthetic_${M}_lite0_small.yaml" "$R/small/model_final.safetensors" \
    train.max_iter=3000 train.lr=0.001 train.warmup_iters=100 "train.step_fractions=[0.7]" "train.init_new_modules=[]"
fi
wait  # a PREBUILD still running
echo "$(date -u +%FT%TZ) $M seed $S: done, $R/res4/model_final.safetensors" >> "$R/chain.log"
