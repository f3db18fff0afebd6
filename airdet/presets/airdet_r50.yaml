# AirDet with ResNet-50 C4; the paper freezes stem, res2 and res3 for this backbone.
base: airdet_r101
name: airdet_r50
model:
  backbone: {name: resnet50_c4, frozen_stages: 3}
