# The A-RPN twin of configs/synthetic_airdet_lite0_res4.yaml (issue 28's A/B with the new levels): the last stage of
# the shipped chain (res4 trained over a res3 feature cache, L2-SP 0.1 towards ImageNet) on the 5,000-episode
# small-level A-RPN (configs/synthetic_arpn_lite0_small.yaml). Its cache is A-RPN's own (the backbone's weights and
# top stage are part of the cache's key). The chain of both models, stage by stage: benchmarks/levels_chain.sh.
#   OMP_NUM_THREADS=1 airdet --threads 1 train configs/synthetic_arpn_lite0_res4.yaml data.synthetic=DIR \
#       --init-weights ARPN_SMALL.safetensors
base: arpn_lite0
model:
  backbone: {frozen_stages: 3}
  rpn:
    fine_anchor_sizes: [8, 11, 16, 23]
  head:
    batch_size_per_image: 64
    fine_pooling_below: 112
data:
  synthetic: outputs/synth_default
  feature_cache: ~/.cache/airdet/features
  shots: 5
  num_workers: 0
train:
  output_dir: outputs/synthetic_arpn_lite0_res4
  seed: 0
  batch_size: 1
  max_iter: 3000                  # on top of the small-level A-RPN's 20,000
  optimizer: sgd
  lr: 0.001
  head_lr_mult: 2.0
  head_modules: [fusion, rpn, aggregator, roi_heads, pyramid]
  weight_decay: 0.0001
  backbone_anchor_decay: 0.1
  warmup_iters: 100
  warmup_factor: 0.1
  step_fractions: [0.7]
  clip_grad_norm: 10.0
  support_res5_grad: false
  checkpoint_period: 500
  log_period: 50
