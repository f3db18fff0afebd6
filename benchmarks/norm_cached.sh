#!/usr/bin/env bash
# Issue 11: AirDet's cached recipe with GroupNorm instead of BatchNorm in SCS, GLR and PRE (model.module_norm=group),
# at the budget of benchmarks/ablation_cached.sh (3,000 episodes) for the given seeds, evaluated alike; its
# BatchNorm rows are that script's pre_glr_scs (seed 0) and benchmarks/ab_cached.sh's airdet_s1 (seed 1).
# Why: with SCS, proposal recall@100 falls from A-RPN's ~75 % to 63-71 % and gains ~5 points when SCS's BatchNorm
# uses each forward's own statistics (benchmarks/proposal_recall.py --bn-batch): training normalises over the 2
# branches of an episode, inference over running averages. A-RPN's modules have no normalisation at all.
#   bash benchmarks/norm_cached.sh [BENCH_DIR] [RUN_DIR] [MAX_ITER] [MAX_IMAGES]   (env: ENGINE, SEEDS="0 1")
set -euo pipefail
RUN_DEFAULT=$HOME/.cache/airdet/runs/norm
source "$(dirname "$0")/cached_lib.sh" "$@"
for s in ${SEEDS:-0 1}; do
  { train_cached "gn_s$s" model.module_norm=group "train.seed=$s"
    python benchmarks/proposal_recall.py --bench "$B" --images 100 --threads 1 "$R/gn_s$s.safetensors" \
      > "$R/recall_gn_s$s.txt" 2>&1
    eval_instance_sets "gn_s$s"; } &
done
wait
cat "$R"/recall_gn_s*.txt | grep recall
