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
RUN_DEFAULT=$HOME/.cache/airdet/runs/ablation
source "$(dirname "$0")/cached_lib.sh" "$@"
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
