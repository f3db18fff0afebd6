#!/usr/bin/env bash
# Issue 11: what makes AirDet's training-seed spread ~5x A-RPN's, its initial weights or its episode stream?
# AirDet's cached recipe at N episodes with the two seeds crossed: (init 0, data 1) and (init 1, data 0), one
# thread each, side by side; with the diagonal (init 0, data 0) = benchmarks/ablation_cached.sh's pre_glr_scs and
# (init 1, data 1) = benchmarks/ab_cached.sh's airdet_s1 at the same N, all four are evaluated alike (3 shots,
# 5 support groups, MAX_IMAGES test images). The model seed is train.seed, the episode stream's train.data_seed.
#   bash benchmarks/seed_split.sh [BENCH_DIR] [RUN_DIR] [MAX_ITER] [MAX_IMAGES]   (env: ENGINE)
set -euo pipefail
RUN_DEFAULT=$HOME/.cache/airdet/runs/seed_split
source "$(dirname "$0")/cached_lib.sh" "$@"
{ train_cached i0d1 train.seed=0 train.data_seed=1; eval_instance_sets i0d1; } &
{ train_cached i1d0 train.seed=1 train.data_seed=0; eval_instance_sets i1d0; } &
wait
python benchmarks/ab_summary.py --eval i0d1="$R/eval/i0d1" i1d0="$R/eval/i1d0" --runs i0d1="$R/i0d1" i1d0="$R/i1d0"
