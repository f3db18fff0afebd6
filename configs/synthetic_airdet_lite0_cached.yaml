# Heads-only training over a feature cache (issue 11, 2026-12-13): the ImageNet backbone frozen up to res4, its
# features of 1,200 rendered base-class scenes and 600 classes x 8 support shots cached once under
# data.feature_cache (~2 GB, built in parallel, reused when its manifest matches), so a step runs only SCS, the RPN,
# res5, GLR and the relation head with PRE: ~8x the episodes per CPU-second of live rendering
# (docs/benchmarks/train_speed.md). SGD at 0.002 with the head group x2 (the second session's finding: AdamW 1e-4
# starved the proposals), the release's 32-512 px anchors (the new 16-362 px ones gave fewer proposals in the heads
# runs, docs/results.md). configs/synthetic_arpn_lite0_cached.yaml is the same with SCS, GLR and PRE off; one seed
# starts their shared modules bit-identically, and both read the same cache.
#   OMP_NUM_THREADS=1 airdet train configs/synthetic_airdet_lite0_cached.yaml data.synthetic=DIR
base: airdet_lite0
model:
  backbone: {frozen_stages: 4}
  head:
    batch_size_per_image: 64      # ROIs sampled per branch (128 as released)
data:
  synthetic: outputs/synth_default  # or data.synthetic=DIR (a benchmark with a validation split: airdet bench validation)
  feature_cache: ~/.cache/airdet/features
  shots: 5
  num_workers: 0                  # episodes are read from memory maps in the training process
train:
  output_dir: outputs/synthetic_airdet_lite0_cached
  seed: 0
  batch_size: 1                   # one 2-way 5-shot episode per iteration
  max_iter: 15000                 # (7,000 in the 2026-12-13 A/B; 15,000 since 2026-12-14, issue 11)
  optimizer: sgd
  lr: 0.002
  head_lr_mult: 2.0
  head_modules: [fusion, rpn, aggregator, roi_heads]
  weight_decay: 0.0001
  warmup_iters: 200
  warmup_factor: 0.1
  step_fractions: [0.8]
  clip_grad_norm: 10.0
  support_res5_grad: false        # res5 learns from the queries only: the crops' backward was most of a step
  checkpoint_period: 500
  log_period: 50
