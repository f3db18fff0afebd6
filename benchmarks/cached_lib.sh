# Shared by the cached-recipe experiments (benchmarks/ablation_cached.sh, anchors_cached.sh, seed_split.sh): their
# arguments, one resumable training run of configs/synthetic_airdet_lite0_cached.yaml with overrides, its export,
# and its evaluation on both instance sets. Sourced, not run:
#   RUN_DEFAULT=DIR; source "$(dirname "$0")/cached_lib.sh" "$@"   -> B, R, N, I, E set; benchmark built
# Arguments: [BENCH_DIR] [RUN_DIR] [MAX_ITER (3000)] [MAX_IMAGES (100)]; env ENGINE (torch | onnxruntime).
B=${1:-$HOME/.cache/airdet/synth_default_val}
R=${2:-$RUN_DEFAULT}
N=${3:-3000}
I=${4:-100}
E=${ENGINE:-torch}
[ -f "$B/manifest.json" ] || airdet bench build --preset default --out "$B" --no-progress
[ -f "$B/val_splits.json" ] || airdet bench validation --bench "$B"
mkdir -p "$R"

# train_cached NAME OVERRIDE...: train (or resume, or skip when finished) R/NAME, then export it to R/NAME.safetensors.
# A new cache is built by whichever run takes its build lock first; the others wait on the lock.
train_cached() {
  local name=$1 out="$R/$1" resume=()
  shift
  [ -f "$out/last_checkpoint" ] && resume=(--resume)
  [ -f "$out/model_final.safetensors" ] || airdet --threads 1 train configs/synthetic_airdet_lite0_cached.yaml \
    "data.synthetic=$B" "train.output_dir=$out" "train.max_iter=$N" "$@" "${resume[@]}" --no-progress \
    >> "$R/$name.log" 2>&1
  [ -f "$R/$name.safetensors" ] || airdet export "$out" "$R/$name.safetensors"
}

# eval_instance_sets NAME: both instance sets, 3 shots, 5 support groups, the first I images -> R/eval/NAME/SET.
eval_instance_sets() {
  local s
  for s in indomain_instance crossdomain_instance; do
    [ -f "$R/eval/$1/$s/report.json" ] || airdet --threads 1 eval --method model --engine "$E" \
      --checkpoint "$R/$1.safetensors" --coco "$B/$s/test/instances.json" \
      --support-coco "$B/$s/supports/instances.json" --shots 3 --groups 5 --max-images "$I" \
      --out "$R/eval/$1/$s" > "$R/eval_$1_$s.log" 2>&1
  done
}
