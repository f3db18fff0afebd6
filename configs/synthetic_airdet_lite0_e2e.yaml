# The optional end-to-end stage of issue 11: starts from a heads-only result (configs/synthetic_airdet_lite0_cached.yaml)
# and trains the backbone from res3 up at a tenth of the heads' rate, on episodes rendered live (new scenes, flips
# and a per-draw scale, which the cache gives up). On this CPU a step costs ~5 s, so the stage is short; on a GPU it
# is where episodes are cheap. configs/synthetic_arpn_lite0_e2e.yaml is the same with SCS, GLR and PRE off.
#   OMP_NUM_THREADS=1 airdet train configs/synthetic_airdet_lite0_e2e.yaml data.synthetic=DIR \
#       --init-weights RUN/model_final.safetensors
base: airdet_lite0
model:
  backbone: {frozen_stages: 2}    # stem and res2 stay ImageNet's; res3, res4 (and res5) adapt
  head:
    batch_size_per_image: 64      # as in the heads-only stage it starts from
data:
  synthetic: outputs/synth_default  # or data.synthetic=DIR (the benchmark the heads-only stage trained on)
  shots: 5
  num_workers: 1
train:
  output_dir: outputs/synthetic_airdet_lite0_e2e
  seed: 0
  batch_size: 1                   # one 2-way 5-shot episode per iteration
  max_iter: 1000
  optimizer: sgd
  lr: 0.0002                      # the backbone's rate: a tenth of the head group's
  head_lr_mult: 10.0              # the modules trained from scratch at 0.002 (half their heads-only rate)
  head_modules: [fusion, rpn, aggregator, roi_heads]
  early_backbone_lr_mult: 1.0     # res3 at the backbone's (already low) rate
  weight_decay: 0.0001
  warmup_iters: 100               # a new optimizer state: ramp up before the backbone moves
  warmup_factor: 0.1
  step_fractions: [0.8]
  clip_grad_norm: 10.0
  checkpoint_period: 100
  log_period: 20
