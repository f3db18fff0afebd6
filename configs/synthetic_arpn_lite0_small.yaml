# The A-RPN twin of configs/synthetic_airdet_lite0_small.yaml (issue 28's A/B with the new levels): SCS, GLR and PRE
# off, the same stride-8 RPN level (fed by res3's own correlation: A-RPN has no cross-scale fusion) and the same P4
# pooling of ROIs under 112 px, warm-started from the 15,000-episode A-RPN (configs/synthetic_arpn_lite0_cached.yaml).
# The chain of both models, stage by stage: benchmarks/levels_chain.sh.
#   OMP_NUM_THREADS=1 airdet train configs/synthetic_arpn_lite0_small.yaml data.synthetic=DIR \
#       --init-weights ARPN.safetensors
base: arpn_lite0
model:
  backbone: {frozen_stages: 4}
  rpn:
    fine_anchor_sizes: [8, 11, 16, 23]
  head:
    batch_size_per_image: 64      # ROIs sampled per branch (128 as released)
    fine_pooling_below: 112
data:
  synthetic: outputs/synth_default  # or data.synthetic=DIR (a benchmark with a validation split)
  feature_cache: ~/.cache/airdet/features
  shots: 5
  num_workers: 0
train:
  output_dir: outputs/synthetic_arpn_lite0_small
  seed: 0
  batch_size: 1
  max_iter: 5000                  # on top of the 15,000-episode A-RPN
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
