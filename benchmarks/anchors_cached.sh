#!/usr/bin/env bash
# Issue 11, anchors at equal budget: AirDet's cached recipe (the ablation's +PRE+GLR+SCS row) with the anchors
# fitted to the objects' sizes (16-362 px in sqrt(2) steps, centred 8 px into the stride-16 cell; 80 % coverage at
# IoU 0.5 against the release's 73 %, docs/benchmarks/anchor_coverage.md), the same seed, cache and iterations as
# benchmarks/ablation_cached.sh, evaluated the same way; the release-anchor row to compare with is that script's
# pre_glr_scs. One thread.
#   bash benchmarks/anchors_cached.sh [BENCH_DIR] [RUN_DIR] [MAX_ITER] [MAX_IMAGES]   (env: ENGINE)
set -euo pipefail
B=${1:-$HOME/.cache/airdet/synth_default_val}
R=${2:-$HOME/.cache/airdet/runs/ablation}
N=${3:-3000}
I=${4:-100}
E=${ENGINE:-torch}
name=pre_glr_scs_anchors16
out="$R/$name" resume=""
mkdir -p "$R"
[ -f "$out/last_checkpoint" ] && resume="--resume"
# shellcheck disable=SC2086
[ -f "$out/model_final.safetensors" ] || airdet --threads 1 train configs/synthetic_airdet_lite0_cached.yaml \
  "data.synthetic=$B" "train.output_dir=$out" "train.max_iter=$N" \
  "model.rpn.anchor_sizes=[16,23,32,45,64,91,128,181,256,362]" model.rpn.anchor_offset=8.0 $resume --no-progress \
  >> "$R/$name.log" 2>&1
[ -f "$R/$name.safetensors" ] || airdet export "$out" "$R/$name.safetensors"
for s in indomain_instance crossdomain_instance; do
  [ -f "$R/eval/$name/$s/report.json" ] || airdet --threads 1 eval --method model --engine "$E" \
    --checkpoint "$R/$name.safetensors" --coco "$B/$s/test/instances.json" \
    --support-coco "$B/$s/supports/instances.json" --shots 3 --groups 5 --max-images "$I" \
    --out "$R/eval/$name/$s" > "$R/eval_${name}_$s.log" 2>&1
done
python benchmarks/ab_summary.py --baseline pre_glr_scs --eval pre_glr_scs="$R/eval/pre_glr_scs" \
  "$name=$R/eval/$name" --runs pre_glr_scs="$R/pre_glr_scs" "$name=$R/$name"
