# Small objects (issue 28, 2026-12-18): the cached heads-only recipe (configs/synthetic_airdet_lite0_cached.yaml)
# with the two small-object levels, warm-started from the shipped airdet_lite0: a stride-8 RPN level fed by SCS's
# cross-scale fusion (anchors 8-23 px beside the shipped stride-16 32-512 px: benchmarks/anchor_coverage.py) and
# ROI pooling of ROIs under 112 px from a stride-16 P4 (upsampled res5 + a lateral of res4, starting at zero).
# The new modules start from the seed; everything else from the checkpoint:
#   OMP_NUM_THREADS=1 airdet train configs/synthetic_airdet_lite0_small.yaml data.synthetic=DIR \
#       --init-weights airdet/assets/models/airdet_lite0.safetensors
base: airdet_lite0
model:
  backbone: {frozen_stages: 4}
  rpn:
    fine_anchor_sizes: [8, 11, 16, 23]
  head:
    batch_size_per_image: 64      # ROIs sampled per branch (128 as released)
    fine_pooling_below: 112
data:
  synthetic: outputs/synth_default  # or data.synthetic=DIR (a benchmark with a validation split: airdet bench validation)
  feature_cache: ~/.cache/airdet/features
  shots: 5
  num_workers: 0
train:
  output_dir: outputs/synthetic_airdet_lite0_small
  seed: 0
  batch_size: 1
  max_iter: 5000                  # on top of the shipped model's 15,000
  optimizer: sgd
  lr: 0.002
  head_lr_mult: 2.0
  head_modules: [fusion, rpn, aggregator, roi_heads, pyramid]
  init_new_modules: [fusion.fine_, rpn.fine_, pyramid.]
  weight_decay: 0.0001
  warmup_iters: 200
  warmup_factor: 0.1
  step_fractions: [0.8]
  clip_grad_norm: 10.0
  support_res5_grad: false
  checkpoint_period: 500
  log_period: 50
