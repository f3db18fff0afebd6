# The authors' released AirDet (ResNet-101 C4, COCO base classes) as it computes: detectron2's MSRA ImageNet
# backbone (BGR input, caffe-style mean, std 1 on 0-255 pixels, stride in the 1x1 convs) and the release's numerics
# where this package deliberately differs (model.release_numerics, docs/design.md). Weights come from
#   airdet convert release model_final.pth --out airdet_r101_release.safetensors   (docs/release-weights.md)
# and the paper's R-101 recipe starts from
#   airdet convert msra R-101.pkl --out r101_msra.safetensors; model.backbone.weights=r101_msra.safetensors
name: airdet_r101_release
model:
  release_numerics: true
  module_init: release
  backbone:
    name: resnet101_c4
    weights: null              # a converted release checkpoint carries every weight
    frozen_stages: 1
    stride_in_1x1: true
    pixel_order: bgr
    # detectron2's PIXEL_MEAN [103.530, 116.280, 123.675] (BGR) and PIXEL_STD [1, 1, 1] on 0-255 pixels
    pixel_mean: [0.40600, 0.45600, 0.48500]
    pixel_std: [0.00392156862745098, 0.00392156862745098, 0.00392156862745098]
