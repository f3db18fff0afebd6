# AirDet on EfficientNet-Lite0 for CPUs and embedded GPUs. Narrow heads: the release's box MLP alone on a
# 2048x7x7 input has ~100M parameters; here the ROI features are 320x7x7 and every head is a few hundred wide.
# res5 runs once per image ("shared" ROI pooling), so an extra class costs only its head, not a backbone pass.
name: airdet_lite0
model:
  # At scale 1 the SCS term is ~5 % of the res4 attention term's rms in the RPN input (measured on the demo set,
  # docs/benchmarks/module_health.md): 10 makes it about half, so SCS shapes the proposals from the first step.
  scs_init_scale: 10.0
  backbone: {name: efficientnet_lite0, weights: imagenet, frozen_stages: 1}
  input:
    min_size_train: [384, 416, 448, 480, 512]
    min_size_test: 480
    max_size: 800
    support_size: 256
  rpn:
    pre_nms_top_n_train: 2000
    post_nms_top_n_train: 512
    pre_nms_top_n_test: 1000
  head:
    roi_pooling: shared
    global_hidden: 256
    patch_channels: 128
    patch_out_channels: 320
    box_hidden: 256
    pre_hidden: 128
    glr_conv_channels: 320
    glr_relation_channels: 128
    glr_mlp_channels: 128
