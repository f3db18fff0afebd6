# Object-free scenes (issue 28, item 4, 2026-12-20): the small-object recipe (configs/synthetic_airdet_lite0_small.yaml)
# continued from the shipped airdet_lite0 with 300 object-free scenes beside the cache's 1,200 (a background crop
# with 0-3 unannotated objects, none of the episode's classes: every branch of their episodes is negative), each
# giving the classification loss its 32 hardest ROIs. The A/B control is this file with
# data.cache_empty_scenes=0 model.head.empty_query_rois=1 (the same continued training without them):
#   OMP_NUM_THREADS=1 airdet --threads 1 train configs/synthetic_airdet_lite0_background.yaml data.synthetic=DIR \
#       --init-weights airdet/assets/models/airdet_lite0.safetensors
base: airdet_lite0
model:
  backbone: {frozen_stages: 4}
  rpn:
    fine_anchor_sizes: [8, 11, 16, 23]
  head:
    batch_size_per_image: 64
    fine_pooling_below: 112
    empty_query_rois: 32
data:
  synthetic: outputs/synth_default
  feature_cache: ~/.cache/airdet/features
  cache_empty_scenes: 300
  shots: 5
  num_workers: 0
train:
  output_dir: outputs/synthetic_airdet_lite0_background
  seed: 0
  batch_size: 1
  max_iter: 3000                  # on top of the shipped model's 20,000
  optimizer: sgd
  lr: 0.001
  head_lr_mult: 2.0
  head_modules: [fusion, rpn, aggregator, roi_heads, pyramid]
  weight_decay: 0.0001
  warmup_iters: 100
  warmup_factor: 0.1
  step_fractions: [0.7]
  clip_grad_norm: 10.0
  support_res5_grad: false
  checkpoint_period: 500
  log_period: 50
