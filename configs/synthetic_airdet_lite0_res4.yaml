# Features adapted to matching (issue 28, item 2): the shipped airdet_lite0's last stage (since 2026-12-21; before,
# configs/synthetic_airdet_lite0_background.yaml without its object-free scenes, res4 frozen) with res4 trained too. The feature cache then holds the frozen
# stem..res3 outputs (model.backbone.frozen_stages: 3: the scenes' res2/res3, the crops' res3) and each step runs
# res4 on them, at the run's base rate with L2-SP pulling res4 and res5 towards their ImageNet weights
# (train.backbone_anchor_decay) instead of towards zero. A new cache (~2 GB, built once, as the res4 one).
#   OMP_NUM_THREADS=1 airdet --threads 1 train configs/synthetic_airdet_lite0_res4.yaml data.synthetic=DIR \
#       --init-weights SMALL.safetensors   (the 5,000-episode small-level model: benchmarks/levels_chain.sh)
base: airdet_lite0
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
  output_dir: outputs/synthetic_airdet_lite0_res4
  seed: 0
  batch_size: 1
  max_iter: 3000                  # on top of the small-level model's 20,000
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
