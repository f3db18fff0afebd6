# Near objects (the near-objects issue): the shipped model's last stage again, from the shipped model, with 20 % of
# the training scenes' objects drawn near the camera (0.5-1.3x the frame's short side, cut by its edges, boxed by
# their visible part) and 20 % of the support shots drawn near (whole), so queries meet supports from about 0.1x to
# 10x their size. A feature cache of its own (the near scenes), built once as the res4 recipe's.
#   OMP_NUM_THREADS=1 airdet --threads 1 train configs/synthetic_airdet_lite0_near.yaml \
#       data.synthetic=~/.cache/airdet/synth_photo_val data.cache_workers=1 train.seed=1 \
#       --init-weights airdet/assets/models/airdet_lite0.safetensors
base: synthetic_airdet_lite0_res4.yaml
data:
  near_fraction: 0.2
  near_support_fraction: 0.2
train:
  output_dir: outputs/synthetic_airdet_lite0_near
