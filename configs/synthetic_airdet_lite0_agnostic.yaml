# One chain for near objects and the class-agnostic first stage: the near recipe (the shipped model's last stage
# again, 20 % of scene objects and support shots near the camera) with the class-agnostic proposal network added
# (model.agnostic_rpn) and trained beside everything else on every object's box of the scenes. The new network
# starts from the shipped model's own fusion and RPN (copied) and the mean kernel of the cached classes' shots; every
# branch also samples its ROIs from the agnostic proposals, so the head learns on what agnostic inference shows it.
# The model runs in any of the three proposal modes; model.proposals picks one at inference.
#   OMP_NUM_THREADS=1 airdet --threads 1 train configs/synthetic_airdet_lite0_agnostic.yaml \
#       data.synthetic=~/.cache/airdet/synth_photo_val data.cache_workers=1 train.seed=1 \
#       --init-weights airdet/assets/models/airdet_lite0.safetensors      (--resume continues it)
base: synthetic_airdet_lite0_near.yaml
model:
  agnostic_rpn: true
train:
  output_dir: outputs/synthetic_airdet_lite0_agnostic
  max_iter: 1000
  checkpoint_period: 250
  head_modules: [fusion, rpn, aggregator, roi_heads, pyramid, agnostic]
  init_new_modules: [agnostic.]
