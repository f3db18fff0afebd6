"""A second ROI pooling level for small objects: FPN's assignment of each ROI to the level that fits its size.

With shared ROI pooling every ROI is pooled a x a (7 x 7) from the stride-32 res5 map, where a 30 px object is one
cell: its 49 pooled values are interpolations of a handful of numbers. ``ROIPyramid`` adds a stride-16 map in
res5's channels, P4 = upsample(res5) + lateral(res4) (FPN's top-down step), and sends ROIs smaller than a size
to it. The lateral 1x1 conv starts at zero, so a trained model with the pyramid added pools what it pooled before
(upsampled res5) until training teaches the lateral what res4 adds.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class ROIPyramid(nn.Module):
    """P4 for small ROIs.

    Args:
        res4_channels, res5_channels: C4 and C5 of the backbone.
        fine_below: ROIs whose side sqrt(w * h) in resized pixels is under this are pooled from P4 (stride 16);
            the rest from res5 (stride 32). 112 px is where a 7 x 7 pool reads fewer than 3.5 res5 cells per side.
    """

    def __init__(self, res4_channels: int, res5_channels: int, fine_below: float) -> None:
        super().__init__()
        if fine_below <= 0:
            raise ValueError(f"fine_below must be > 0 pixels, got {fine_below}")
        self.fine_below = float(fine_below)
        self.lateral = nn.Conv2d(res4_channels, res5_channels, 1)
        nn.init.zeros_(self.lateral.weight)
        nn.init.zeros_(self.lateral.bias)

    def fine_map(self, res4: Tensor, res5: Tensor) -> Tensor:
        """res4 [B, C4, H, W], res5 [B, C5, h, w] -> P4 [B, C5, H, W]."""
        up = F.interpolate(res5, size=res4.shape[-2:], mode="bilinear", align_corners=False)
        return up + self.lateral(res4)

    def is_fine(self, rois: Tensor) -> Tensor:
        """rois [R, 5] (image, XYXY in resized pixels) -> [R] bool, True for the ROIs P4 pools."""
        wh = (rois[:, 3:5] - rois[:, 1:3]).clamp(min=0)
        return wh[:, 0] * wh[:, 1] < self.fine_below ** 2


def merge_by_index(parts: list[Tensor], indices: list[Tensor]) -> Tensor:
    """Rows scattered back into their original order: parts[i] [n_i, ...] hold the rows at indices[i] [n_i] (the
    indices together a permutation of 0..R-1) -> [R, ...]. A gather by the inverse permutation: differentiable and
    traceable (no in-place index writes)."""
    order = torch.cat(indices)
    return torch.cat(parts)[torch.argsort(order)]


__all__ = ["ROIPyramid", "merge_by_index"]
