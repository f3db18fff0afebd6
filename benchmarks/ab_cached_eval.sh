#!/usr/bin/env bash
# Evaluation stage of benchmarks/ab_cached.sh for one exported model: 3 shots, 5 support groups, the first
# MAX_IMAGES test images of the two instance-level novel sets; the validation instance set (selection, never
# reported as a test figure); the demo. One thread; run one per model side by side.
#   bash benchmarks/ab_cached_eval.sh MODEL(airdet|arpn) [BENCH_DIR] [RUN_DIR] [SEED] [MAX_IMAGES]
set -euo pipefail
M=$1
B=${2:-$HOME/.cache/airdet/synth_default_val}
R=${3:-$HOME/.cache/airdet/runs/cached}
S=${4:-0}
N=${5:-40}
CK="$R/${M}_s$S.safetensors"
until [ -f "$R/${M}_s$S/model_final.safetensors" ]; do sleep 30; done
[ -f "$CK" ] || airdet export "$R/${M}_s$S" "$CK" --recipe "configs/synthetic_${M}_lite0_cached.yaml"
airdet --threads 1 demo --checkpoint "$CK" --out "$R/demo_${M}_s$S" > "$R/demo_${M}_s$S.log" 2>&1
airdet --threads 1 eval --method model --checkpoint "$CK" --coco "$B/val_indomain_instance/test/instances.json" \
  --support-coco "$B/val_indomain_instance/supports/instances.json" --shots 3 --groups 3 --max-images 30 \
  --out "$R/eval/${M}_s$S/val_indomain_instance" > "$R/eval_${M}_s${S}_val.log" 2>&1
for s in indomain_instance crossdomain_instance; do
  airdet --threads 1 eval --method model --checkpoint "$CK" --coco "$B/$s/test/instances.json" \
    --support-coco "$B/$s/supports/instances.json" --shots 3 --groups 5 --max-images "$N" \
    --out "$R/eval/${M}_s$S/$s" > "$R/eval_${M}_s${S}_$s.log" 2>&1
done
