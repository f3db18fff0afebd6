#!/usr/bin/env bash
# Evaluation stage of benchmarks/ab_cached.sh for one model: waits for its run to finish and exports it, then runs
# the given stages, one thread: demo (the shipped demo set), val (the validation instance set: 3 shots, 3 groups,
# 30 images; for selection, never a test figure), or a test set name (3 shots, 5 support groups, the first
# MAX_IMAGES images). Run several side by side, one per core.
#   MAX_IMAGES=40 bash benchmarks/ab_cached_eval.sh MODEL(airdet|arpn) STAGE... (env: BENCH, RUNS, SEED, ENGINE, MAX_ITER)
# ENGINE=onnxruntime evaluates through the ONNX Runtime engine (same detections as torch within 1e-3 in score,
# tests/test_onnx_engine.py; about 1.5x faster on one core at 20 classes).
set -euo pipefail
M=$1; shift
B=${BENCH:-$HOME/.cache/airdet/synth_default_val}
R=${RUNS:-$HOME/.cache/airdet/runs/cached}
S=${SEED:-0}
N=${MAX_IMAGES:-40}
E=${ENGINE:-torch}
CK="$R/${M}_s$S.safetensors"
until [ -f "$R/${M}_s$S/model_final.safetensors" ]; do sleep 20; done
# (a twin chain may be exporting the same run: atomic writes, the first file to land is used)
# --recipe certifies the committed recipe (15,000 iterations); MAX_ITER=N for a run of another length
recipe=(--recipe "configs/synthetic_${M}_lite0_cached.yaml")
[ "${MAX_ITER:-15000}" = 15000 ] || recipe=()
[ -f "$CK" ] || airdet export "$R/${M}_s$S" "$CK" "${recipe[@]}" > "$R/export_${M}_s$S.log" 2>&1 || true
[ -f "$CK" ] || { echo "export of $R/${M}_s$S failed: $R/export_${M}_s$S.log"; exit 1; }
for stage in "$@"; do
  case $stage in
    demo) airdet --threads 1 demo --checkpoint "$CK" --out "$R/demo_${M}_s$S" > "$R/demo_${M}_s$S.log" 2>&1 ;;
    val) airdet --threads 1 eval --method model --engine "$E" --checkpoint "$CK" \
           --coco "$B/val_indomain_instance/test/instances.json" \
           --support-coco "$B/val_indomain_instance/supports/instances.json" --shots 3 --groups 3 --max-images 30 \
           --out "$R/eval/${M}_s$S/val_indomain_instance" > "$R/eval_${M}_s${S}_val.log" 2>&1 ;;
    *) airdet --threads 1 eval --method model --engine "$E" --checkpoint "$CK" --coco "$B/$stage/test/instances.json" \
         --support-coco "$B/$stage/supports/instances.json" --shots 3 --groups 5 --max-images "$N" \
         --out "$R/eval/${M}_s$S/$stage" > "$R/eval_${M}_s${S}_$stage.log" 2>&1 ;;
  esac
done
