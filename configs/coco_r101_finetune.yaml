# The paper's fine-tuned rows: lr 0.001 for about 3000 iterations on the K-shot novel data. A fine-tuning recipe
# holds only a train: mapping, applied over the checkpoint's own config (the model is the checkpoint's):
#   airdet finetune --checkpoint outputs/coco_r101_base/model_final.safetensors --coco ... --classes ... --shots 3 \
#       --recipe configs/coco_r101_finetune.yaml
train:
  lr: 0.001
  max_iter: 3000
  warmup_iters: 100
  steps: [3000]
  checkpoint_period: 1000
