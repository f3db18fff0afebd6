"""ResNet-50/101 in the C4 design: res2-res4 as the backbone, res5 as the ROI head (torchvision definitions)."""
from __future__ import annotations

import warnings
from pathlib import Path

import torch
from torch import Tensor, nn
from torchvision.models import ResNet50_Weights, ResNet101_Weights, resnet50, resnet101
from torchvision.ops.misc import FrozenBatchNorm2d

from .base import Backbone

_BUILDERS = {"resnet50_c4": (resnet50, ResNet50_Weights.IMAGENET1K_V1),
             "resnet101_c4": (resnet101, ResNet101_Weights.IMAGENET1K_V1)}


class ResNetC4(Backbone):
    """ResNet with frozen BN; weights from torchvision's enum, a local state-dict file, or random init.

    Args:
        name: "resnet50_c4" or "resnet101_c4".
        weights: "imagenet" (torchvision's download; needs internet the first time), a path to a torchvision
            ResNet state dict (safetensors or a plain tensor file, loaded without unpickling objects), or None for
            random init (with a warning).
        frozen_stages: how many stages get no gradient: 0 none, 1 the stem, 2 stem + res2, 3 also res3.
        stride_in_1x1: put each stage's stride 2 in its first block's 1x1 conv (MSRA / detectron2 weights, the
            release) instead of its 3x3 conv (torchvision's ResNet v1.5). Same parameters, other features.
    """

    pixel_mean = (0.485, 0.456, 0.406)
    pixel_std = (0.229, 0.224, 0.225)

    def __init__(self, name: str, weights: str | None = "imagenet", frozen_stages: int = 1,
                 stride_in_1x1: bool = False) -> None:
        super().__init__()
        builder, enum = _BUILDERS[name]
        # zero_init_residual: each block starts as the identity, so a randomly initialised network with frozen
        # (unit) BN statistics does not blow its activations up over 33 blocks. Loaded weights overwrite it.
        net = builder(weights=None, norm_layer=FrozenBatchNorm2d, zero_init_residual=True)
        if weights == "imagenet":
            net.load_state_dict(enum.get_state_dict(progress=True))
        elif weights:
            missing, unexpected = net.load_state_dict(load_state_dict_file(weights), strict=False)
            # the ImageNet classifier is never used; a backbone file without it (a converted MSRA .pkl) is whole
            missing = [k for k in missing if not k.startswith("fc.")]
            if missing or unexpected:
                raise ValueError(f"{weights}: not a {name} state dict; missing {missing[:5]}, unexpected "
                                 f"{unexpected[:5]}")
        else:
            warnings.warn(f"{name}: no weights given, the backbone is randomly initialised", stacklevel=2)
        if stride_in_1x1:
            for layer in (net.layer2, net.layer3, net.layer4):
                layer[0].conv1.stride, layer[0].conv2.stride = (2, 2), (1, 1)
        self.stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool)
        self.res2, self.res3, self.res4, self.res5 = net.layer1, net.layer2, net.layer3, net.layer4
        self.channels = {"res2": 256, "res3": 512, "res4": 1024, "res5": 2048}
        self.freeze([self.stem, self.res2, self.res3, self.res4][:frozen_stages])


def load_state_dict_file(path: str | Path) -> dict[str, Tensor]:
    """Read a state dict from safetensors, or from a torch file with ``weights_only=True`` (no arbitrary objects)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"backbone weights file not found: {path}")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    state = torch.load(path, map_location="cpu", weights_only=True)
    return state.get("state_dict", state) if isinstance(state, dict) else state
