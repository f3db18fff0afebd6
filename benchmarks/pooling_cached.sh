#!/usr/bin/env bash
# Issue 11: does pooling ROIs from res4 (stride 16) help small objects? AirDet's cached recipe with the C4 design
# (model.head.roi_pooling=per_roi: ROIAlign 14x14 on res4, then res5 on every ROI, the paper's) against the recipe's
# shared pooling (res5 once per image, ROIAlign 7x7 on the stride-32 map, where an object under 32 px covers less
# than one cell). Both runs side by side (one thread each) with one seed and budget, over one feature cache, so the
# comparison is same-code and same-machine; compare APs (small objects) and AP in the reports. per_roi runs res5 on
# every ROI: measured on the 2-core machine it trains at 0.29 episodes/s (shared 1.73) and detects 20 classes in 24 s
# an image (shared 1.7 s), so this script needs about 10 h of one core at its defaults; docs/results.md (2026-12-18)
# has the 1,000-episode pair and benchmarks/roi_size_probe.py, which isolates the pooling from the RPN.
#   bash benchmarks/pooling_cached.sh [BENCH_DIR] [RUN_DIR] [MAX_ITER] [MAX_IMAGES]   (env: ENGINE, SEED=0)
set -euo pipefail
RUN_DEFAULT=$HOME/.cache/airdet/runs/pooling
source "$(dirname "$0")/cached_lib.sh" "$@"
S=${SEED:-0}
{ train_cached "per_roi_s$S" model.head.roi_pooling=per_roi "train.seed=$S"; eval_instance_sets "per_roi_s$S"; } &
{ train_cached "shared_s$S" model.head.roi_pooling=shared "train.seed=$S"; eval_instance_sets "shared_s$S"; } &
wait
python benchmarks/ab_summary.py --baseline "shared_s$S" --eval "shared_s$S=$R/eval/shared_s$S" \
  "per_roi_s$S=$R/eval/per_roi_s$S" --runs "shared_s$S=$R/shared_s$S" "per_roi_s$S=$R/per_roi_s$S"
