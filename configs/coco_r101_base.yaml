# The paper's COCO base training (appendix; release notes): ResNet-101 C4, 60 base classes, 2-way 10-shot
# episodes, batch 8 over 4-8 GPUs, lr 0.004 (head 0.008, res2/res3 0.002), warmup 1000, steps 60k / 80k, 80k iters.
#   torchrun --nproc_per_node 4 -m airdet.cli train configs/coco_r101_base.yaml \
#       data.train_json=coco/annotations/instances_train2017.json data.train_images=coco/train2017
base: airdet_r101
name: airdet_r101_coco_base
data:
  coco_protocol: true
  min_area: 1024
  shots: 10
  ways: 2
  num_workers: 4
train:
  output_dir: outputs/coco_r101_base
  batch_size: 8
  max_iter: 80000
  lr: 0.004
  head_lr_mult: 2.0
  early_backbone_lr_mult: 0.5
  warmup_iters: 1000
  warmup_factor: 0.1
  steps: [60000, 80000]
  checkpoint_period: 5000
