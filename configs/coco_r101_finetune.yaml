# The paper's fine-tuned rows: lr 0.001 for about 3000 iterations on the K-shot novel data. Used as overrides:
#   airdet finetune --checkpoint outputs/coco_r101_base/model_final.safetensors --coco ... --classes ... --shots 3 \
#       train.lr=0.001 train.max_iter=3000 train.warmup_iters=100 train.steps=[3000]
base: coco_r101_base.yaml
name: airdet_r101_coco_finetune
train:
  lr: 0.001
  max_iter: 3000
  warmup_iters: 100
  steps: [3000]
  checkpoint_period: 1000
