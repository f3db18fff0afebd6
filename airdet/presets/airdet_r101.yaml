# AirDet as in the paper: ResNet-101 C4, SCS + GLR + PRE, release head widths. Only the stem is frozen.
name: airdet_r101
model:
  backbone: {name: resnet101_c4, weights: imagenet, frozen_stages: 1}
