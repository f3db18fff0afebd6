"""Support-guided feature fusion that feeds the RPN: SCS (paper Sec. 4.2) and A-RPN's single-scale attention.

Both take query feature maps batched over *branches* (one branch = one query image paired with one class) and
one support kernel per branch and level, and return the RPN's input maps: [stride 16] as in the paper, or
[stride 16, stride 8] with ``fine=True``, a second level on res3 for objects a stride-16 cell is too coarse for.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .backbones.base import STRIDES
from .relations import ChannelRelation, conv_bn_relu, depthwise_correlate
from .roi_ops import roi_align_c4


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
    """A-RPN's support attention: depth-wise correlation of res4 with the support's res4 kernel, nothing else (and,
    with ``fine``, of res3 with its res3 kernel for the stride-8 level)."""

    def __init__(self, fine: bool = False) -> None:
        super().__init__()
        self.fine = fine
        self.levels = ("res3", "res4") if fine else ("res4",)

    def forward(self, query: dict[str, Tensor], kernels: dict[str, Tensor]) -> list[Tensor]:
        """query[level]: [N, C_l, H_l, W_l]; kernels[level]: [N, C_l] -> [[N, C4, H4, W4]] (+ [N, C3, H3, W3])."""
        maps = [depthwise_correlate(query["res4"], kernels["res4"])]
        if self.fine:
            maps.append(depthwise_correlate(query["res3"], kernels["res3"]))
        return maps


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
        fine: also return a stride-8 map for a second RPN level: res3's correlation plus the fused map averaged
            to stride 8 and projected to res3 channels (the cross-scale fusion then feeds both levels).
    """

    levels = ("res2", "res3", "res4")

    def __init__(self, channels: tuple[int, int, int], fused_channels: int, init_scale: float = 1.0,
                 downsample: str = "area", norm: str = "batch", fine: bool = False) -> None:
        super().__init__()
        if downsample not in ("area", "bicubic"):
            raise ValueError(f"downsample must be 'area' or 'bicubic', got {downsample!r}")
        self.downsample = downsample
        c2, c3, c4 = channels
        self.project3 = conv_bn_relu(c3, c2, norm=norm)
        self.channel_relation = ChannelRelation(c2, fused_channels, norm)
        self.project4 = conv_bn_relu(fused_channels, c4, norm=norm)
        self.scale = nn.Parameter(torch.tensor(float(init_scale)))
        self.fine = fine
        if fine:
            self.fine_project = conv_bn_relu(fused_channels, c3, norm=norm)
            self.fine_scale = nn.Parameter(torch.tensor(float(init_scale)))

    def resize(self, x: Tensor, size: tuple[int, int]) -> Tensor:
        # Area averaging, not the release's bicubic resize: a 4x bicubic downsample without antialiasing reads
        # only a sixteenth of the fused map and aliases small objects, which SCS exists to help.
        if self.downsample == "area":
            return area_downsample(x, size)
        return F.interpolate(x, size=size, mode="bicubic", align_corners=False)

    def forward(self, query: dict[str, Tensor], kernels: dict[str, Tensor]) -> list[Tensor]:
        """query[level]: [N, C_l, H_l, W_l]; kernels[level]: [N, C_l] -> [[N, C4, H4, W4]], with ``fine``
        [[N, C4, H4, W4], [N, C3, H3, W3]]."""
        r2 = depthwise_correlate(query["res2"], kernels["res2"])
        c3 = depthwise_correlate(query["res3"], kernels["res3"])
        r3 = F.interpolate(self.project3(c3), size=r2.shape[-2:], mode="nearest")
        fused = self.channel_relation(r2, r3)  # [N, fused, H2, W2]
        r4 = depthwise_correlate(query["res4"], kernels["res4"])
        maps = [r4 + self.scale * self.project4(self.resize(fused, r4.shape[-2:]))]
        if self.fine:
            maps.append(c3 + self.fine_scale * self.fine_project(self.resize(fused, c3.shape[-2:])))
        return maps


def shot_kernels(feats: dict[str, Tensor], boxes: Tensor, levels: tuple[str, ...], pooler_size: int
                 ) -> dict[str, Tensor]:
    """Each support shot's RPN kernel per level: {level: [N, K, C_level]} from the crops' feature maps
    ({level: [N * K, C, h, w]}) and the boxes in the crops [N, K, 4].

    R_s with Conv and MLP fixed to 1, i.e. the spatial mean of a ROIAlign of the box (reference notes); the class's
    kernel is the mean of its shots' kernels.
    """
    n, k = boxes.shape[:2]
    idx = torch.arange(n * k, device=boxes.device, dtype=boxes.dtype)[:, None]
    rois = torch.cat([idx, boxes.reshape(-1, 4)], dim=1)
    s = pooler_size
    return {level: roi_align_c4(feats[level], rois, (s, s), 1.0 / STRIDES[level])
            .mean(dim=(2, 3)).unflatten(0, (n, -1)) for level in levels}
