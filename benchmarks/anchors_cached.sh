#!/usr/bin/env bash
# Issue 11, anchors at equal budget: AirDet's cached recipe (the ablation's +PRE+GLR+SCS row) with the anchors
# fitted to the objects' sizes (16-362 px in sqrt(2) steps, centred 8 px into the stride-16 cell; 80 % coverage at
# IoU 0.5 against the release's 73 %, docs/benchmarks/anchor_coverage.md), the same seed, cache and iterations as
# benchmarks/ablation_cached.sh, evaluated the same way; the release-anchor row to compare with is that script's
# pre_glr_scs. One thread.
#   bash benchmarks/anchors_cached.sh [BENCH_DIR] [RUN_DIR] [MAX_ITER] [MAX_IMAGES]   (env: ENGINE)
set -euo pipefail
RUN_DEFAULT=$HOME/.cache/airdet/runs/ablation
source "$(dirname "$0")/cached_lib.sh" "$@"
name=pre_glr_scs_anchors16
train_cached "$name" "model.rpn.anchor_sizes=[16,23,32,45,64,91,128,181,256,362]" model.rpn.anchor_offset=8.0
eval_instance_sets "$name"
python benchmarks/ab_summary.py --baseline pre_glr_scs --eval pre_glr_scs="$R/eval/pre_glr_scs" \
  "$name=$R/eval/$name" --runs pre_glr_scs="$R/pre_glr_scs" "$name=$R/$name"
