# ResNet-50 variant: stem, res2 and res3 frozen, 120k iterations (paper appendix).
base: coco_r101_base.yaml
name: airdet_r50_coco_base
model:
  backbone: {name: resnet50_c4, frozen_stages: 3}
train:
  output_dir: outputs/coco_r50_base
  max_iter: 120000
  steps: [90000, 120000]
