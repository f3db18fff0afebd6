# The class-agnostic proposal network trained alone on the shipped model (the class-agnostic first stage issue):
# every other module frozen (train.trainable_modules), so the shared and per-class modes stay exactly the shipped
# model's, and the agnostic mode is added beside them. Same scenes and feature cache as the near + agnostic chain
# (20 % of objects near the camera, so the new network learns boxes as large as the frame).
#   OMP_NUM_THREADS=1 airdet --threads 1 train configs/synthetic_airdet_lite0_agnostic_alone.yaml \
#       data.synthetic=~/.cache/airdet/synth_photo_val data.cache_workers=1 train.seed=1 \
#       --init-weights airdet/assets/models/airdet_lite0.safetensors      (--resume continues it)
base: synthetic_airdet_lite0_agnostic.yaml
train:
  output_dir: outputs/synthetic_airdet_lite0_agnostic_alone
  head_modules: [agnostic]
  trainable_modules: [agnostic]
