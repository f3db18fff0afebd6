"""The backbone contract shared by query and support images (C4 design)."""
from __future__ import annotations

from torch import Tensor, nn
from torchvision.ops.misc import FrozenBatchNorm2d

STRIDES = {"res2": 4, "res3": 8, "res4": 16, "res5": 32}


class Backbone(nn.Module):
    """Feature maps at strides 4/8/16 for SCS, plus the ROI head (res5) that turns pooled res4 features into the
    detection head's input.

    Subclasses set the stages ``stem``, ``res2``, ``res3``, ``res4``, ``res5``, plus ``channels``
    ({"res2", "res3", "res4", "res5"} -> C), ``pixel_mean`` and ``pixel_std`` (RGB, for inputs scaled to [0, 1]).
    """

    channels: dict[str, int]
    pixel_mean: tuple[float, float, float]
    pixel_std: tuple[float, float, float]

    stem: nn.Module
    res2: nn.Module
    res3: nn.Module
    res4: nn.Module
    res5: nn.Module

    def forward(self, images: Tensor) -> dict[str, Tensor]:
        """images: [B, 3, H, W] normalised -> {"res2": [B, C2, H/4, W/4], "res3": ..., "res4": [B, C4, H/16, W/16]}."""
        r2 = self.res2(self.stem(images))
        r3 = self.res3(r2)
        return {"res2": r2, "res3": r3, "res4": self.res4(r3)}

    def roi_head(self, x: Tensor) -> Tensor:
        """res5: [R, C4, h, w] -> [R, C5, h/2, w/2] (its first block has stride 2)."""
        return self.res5(x)

    def freeze(self, stages: list[nn.Module]) -> None:
        """Stop gradients in the given stages (BN is frozen everywhere already)."""
        for stage in stages:
            for p in stage.parameters():
                p.requires_grad_(False)


def freeze_batchnorm(module: nn.Module) -> nn.Module:
    """Replace every BatchNorm2d in ``module`` by a FrozenBatchNorm2d holding the same statistics."""
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            frozen = FrozenBatchNorm2d(child.num_features, eps=child.eps)
            frozen.weight.copy_(child.weight.detach())
            frozen.bias.copy_(child.bias.detach())
            frozen.running_mean.copy_(child.running_mean)
            frozen.running_var.copy_(child.running_var)
            setattr(module, name, frozen)
        else:
            freeze_batchnorm(child)
    return module
