# A-RPN at the heads-only stage: configs/synthetic_airdet_lite0_heads.yaml with SCS, GLR and PRE off (the arpn_lite0
# preset). Everything else, the seed and hence the shared modules' initial weights and the episodes, is the same.
#
# The heads-only stage of the 2026-12-13 recipe (issue 11): the ImageNet backbone is frozen up to res4 (res5, shared
# by queries and supports, still trains), so a CPU step skips the backbone's backward (~70 % of a full step), and
# every module trained from scratch (SCS, RPN, GLR, the relation head with PRE) learns at the head rate with AdamW.
# GLR and PRE start as the exact mean and identity with a learnable path (model.module_init: active), SCS at half
# the res4 term's rms (preset scs_init_scale 10). configs/synthetic_arpn_lite0_heads.yaml is the same with SCS,
# GLR and PRE off; with one seed both start their shared modules bit-identically.
#   OMP_NUM_THREADS=1 airdet train configs/synthetic_airdet_lite0_heads.yaml data.synthetic=DIR train.max_iter=N
base: arpn_lite0
model:
  backbone: {frozen_stages: 4}
  rpn:
    # 16-362 px in x sqrt(2) steps, centred 8 px into the cell: 80 % of the benchmark's boxes reach IoU 0.5 with an
    # anchor (73 % with the release's 32-512; docs/benchmarks/anchor_coverage.md)
    anchor_sizes: [16, 23, 32, 45, 64, 91, 128, 181, 256, 362]
    anchor_offset: 8.0
  head:
    batch_size_per_image: 64      # ROIs sampled per branch (128 as released): the ROIAlign backward halves
data:
  synthetic: outputs/synth_default  # or data.synthetic=DIR, a benchmark built elsewhere
  shots: 5
  num_workers: 0                  # render in the training process: one core per run
train:
  output_dir: outputs/synthetic_arpn_lite0_heads
  seed: 0
  batch_size: 1                   # one 2-way 5-shot episode per iteration
  max_iter: 500
  # docs/results.md (second session): measured on the AirDet twin: with SGD, lr 0.002, head group x2 it recovers the proposals
  # (recall 43.5 % vs 26.1 %) and demo AP50 7.5 vs 2.2: AdamW at 1e-4 was the main cause of its regression.
  # Kept as run, so that the runs above still match their recipe.
  optimizer: adamw
  lr: 0.0001
  head_lr_mult: 1.0
  head_modules: [fusion, rpn, aggregator, roi_heads]
  weight_decay: 0.0001
  warmup_iters: 50
  warmup_factor: 0.1
  step_fractions: [0.8]
  clip_grad_norm: 10.0
  checkpoint_period: 100
  log_period: 25
