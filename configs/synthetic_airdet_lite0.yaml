# The shipped airdet_lite0: trained on the base classes of the `default` synthetic benchmark on a 2-core CPU
# (2 gloo processes x 1 thread, 600 iterations, about 44 minutes). Episodes are rendered on the fly, 2-way 5-shot,
# one episode per process per iteration. Reproduce with the commands in docs/results.md.
base: airdet_lite0
data:
  synthetic: outputs/synth_default   # built by: airdet bench build --preset default --out outputs/synth_default
  shots: 5
  num_workers: 1
train:
  output_dir: outputs/synthetic_airdet_lite0
  seed: 0
  batch_size: 2          # global: one episode per process with 2 processes
  max_iter: 600
  lr: 0.002
  warmup_iters: 50
  steps: [450]
  checkpoint_period: 100
  log_period: 10
