# The shipped airdet_lite0's heads fine-tuned for proposals shared by all classes (model.proposals: shared; issue
# 27): the cached heads-only recipe, from the shipped weights, with each 2-way episode's two branches sampling
# their ROIs from both branches' proposals, so the positive prototype meets the boxes the other class proposed (the
# hard negatives shared inference shows it). Run with --init-weights:
#   OMP_NUM_THREADS=1 airdet --threads 1 train configs/synthetic_airdet_lite0_shared_ft.yaml data.synthetic=DIR \
#       --init-weights airdet/assets/models/airdet_lite0.safetensors
base: synthetic_airdet_lite0_cached.yaml
model:
  proposals: shared
train:
  output_dir: outputs/synthetic_airdet_lite0_shared_ft
  max_iter: 3000
  lr: 0.001                       # half the recipe's: a fine-tune of trained heads
  warmup_iters: 100
  checkpoint_period: 500
