"""Support-guided feature fusion that feeds the RPN: SCS (paper Sec. 4.2) and A-RPN's single-scale attention.

Both take query feature maps batched over *branches* (one branch = one query image paired with one class) and
one support kernel per branch and level, and return the RPN's input map at stride 16.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .relations import ChannelRelation, conv_bn_relu, depthwise_correlate


def area_downsample(x: Tensor, size: tuple[int, int]) -> Tensor:
    """Average x [N, C, H, W] down to ``size``: a plain stride-r average pool where H and W are r times the size (the
    padded maps always are, with the same r), which the ONNX exporter can write for any input size; adaptive
    pooling otherwise. The two give the same averages."""
    h, w = x.shape[-2:]
    r = h // size[0]
    if r >= 1 and h == r * size[0] and w == r * size[1]:
        return F.avg_pool2d(x, kernel_size=r, stride=r)
    return F.adaptive_avg_pool2d(x, size)


class SingleScaleAttention(nn.Module):
    """A-RPN's support attention: depth-wise correlation of res4 with the support's res4 kernel, nothing else."""

    levels = ("res4",)

    def forward(self, query: dict[str, Tensor], kernels: dict[str, Tensor]) -> Tensor:
        """query["res4"]: [N, C4, H4, W4]; kernels["res4"]: [N, C4] -> [N, C4, H4, W4]."""
        return depthwise_correlate(query["res4"], kernels["res4"])


class CrossScaleFusion(nn.Module):
    """SCS: spatial relation on res2, res3, res4, channel relation fusing res2 with res3, merged into res4.

    As released (reference notes), R_s here uses the support's spatial mean as a C x 1 x 1 kernel (its Conv and MLP
    weights fixed to 1). Two exact reorderings make it cheaper than the release without changing its function:
    the res3 projection (1x1 conv + BN + ReLU, a per-pixel map) runs before the nearest upsampling, and the fused
    map is downsampled before its 1x1 projection to res4 channels.

    Args:
        channels: (C2, C3, C4) channels of res2, res3, res4.
        fused_channels: output channels of R_c at stride 4 (512 in the release, 2 x C2).
        init_scale: initial value of the learned scale on the fused branch (uninitialised in the release).
        downsample: "area" (averaging, this package's default) or "bicubic" (the release's resize, for its weights).
        norm: its convs' normalisation, "batch" (as released) or "group" (``relations.norm_layer``).
    """

    levels = ("res2", "res3", "res4")

    def __init__(self, channels: tuple[int, int, int], fused_channels: int, init_scale: float = 1.0,
                 downsample: str = "area", norm: str = "batch") -> None:
        super().__init__()
        if downsample not in ("area", "bicubic"):
            raise ValueError(f"downsample must be 'area' or 'bicubic', got {downsample!r}")
        self.downsample = downsample
        c2, c3, c4 = channels
        self.project3 = conv_bn_relu(c3, c2, norm=norm)
        self.channel_relation = ChannelRelation(c2, fused_channels, norm)
        self.project4 = conv_bn_relu(fused_channels, c4, norm=norm)
        self.scale = nn.Parameter(torch.tensor(float(init_scale)))

    def forward(self, query: dict[str, Tensor], kernels: dict[str, Tensor]) -> Tensor:
        """query[level]: [N, C_l, H_l, W_l]; kernels[level]: [N, C_l] -> [N, C4, H4, W4]."""
        r2 = depthwise_correlate(query["res2"], kernels["res2"])
        r3 = self.project3(depthwise_correlate(query["res3"], kernels["res3"]))
        r3 = F.interpolate(r3, size=r2.shape[-2:], mode="nearest")
        fused = self.channel_relation(r2, r3)  # [N, fused, H2, W2]
        r4 = depthwise_correlate(query["res4"], kernels["res4"])
        # Area averaging, not the release's bicubic resize: a 4x bicubic downsample without antialiasing reads
        # only a sixteenth of the fused map and aliases small objects, which SCS exists to help.
        if self.downsample == "area":
            fused = area_downsample(fused, r4.shape[-2:])
        else:
            fused = F.interpolate(fused, size=r4.shape[-2:], mode="bicubic", align_corners=False)
        return r4 + self.scale * self.project4(fused)
