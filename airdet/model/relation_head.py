"""The multi-relation classifier (A-RPN / FSOD, CVPR 2020): global, local and patch relations, 2-way logits summed."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .relations import init_linear


class MultiRelationClassifier(nn.Module):
    """Scores each (ROI, prototype) pair with [background, foreground] logits.

    Prototype-side terms are computed once per branch and gathered per ROI, so the cost per extra class is the
    per-ROI part only. The patch relation's 1x1 conv over Cat(q, p) is split into its q and p halves, which is
    the same linear map.

    Args:
        channels: C of ROI features and prototypes (C x a x a).
        global_hidden: width of the global relation's MLP (2048 in the release).
        patch_channels: width of the patch relation's convs (512 in the release).
        patch_out_channels: output of the patch relation's last 1x1 conv (2048 in the release).
        local_reduce: "mean" over the a x a positions of the local relation (default), or "sum" as released.
    """

    def __init__(self, channels: int, global_hidden: int, patch_channels: int, patch_out_channels: int,
                 local_reduce: str = "mean") -> None:
        super().__init__()
        if local_reduce not in ("mean", "sum"):
            raise ValueError(f"local_reduce must be 'mean' or 'sum', got {local_reduce!r}")
        self.local_reduce = local_reduce
        self.global_mlp = nn.Sequential(
            nn.Linear(2 * channels, global_hidden), nn.ReLU(inplace=True),
            nn.Linear(global_hidden, global_hidden), nn.ReLU(inplace=True),
        )
        self.global_logits = nn.Linear(global_hidden, 2)
        self.local_conv = nn.Conv2d(channels, channels, 1, bias=False)
        self.local_logits = nn.Linear(channels, 2)
        self.patch_in = nn.Conv2d(2 * channels, patch_channels, 1)
        self.patch_mid = nn.Conv2d(patch_channels, patch_channels, 3)
        self.patch_out = nn.Conv2d(patch_channels, patch_out_channels, 1)
        self.patch_logits = nn.Linear(patch_out_channels, 2)
        for layer in (self.global_mlp[0], self.global_mlp[2], self.local_conv, self.patch_in, self.patch_mid,
                      self.patch_out):
            init_linear(layer, std=0.01)
        for layer in (self.global_logits, self.local_logits, self.patch_logits):
            init_linear(layer, std=0.01)
        self.channels = channels

    def query_maps(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """The query-side 1x1 convs of the local and patch relations (no bias), on any [B, C, H, W] map.

        Both are linear per pixel and ROIAlign is linear, so running them on the whole res5 map once and pooling
        the result equals running them on every pooled ROI; with shared ROI pooling that removes most of the
        per-ROI cost. Returns ([B, C, H, W], [B, patch_channels, H, W]).
        """
        return self.local_conv(x), F.conv2d(x, self.patch_in.weight[:, : self.channels])

    def forward(self, rois: Tensor, prototypes: Tensor, roi_branch: Tensor,
                query_terms: tuple[Tensor, Tensor] | None = None) -> Tensor:
        """Logits [R, 2] for each ROI against its branch's prototype.

        Args:
            rois: [R, C, a, a] ROI features.
            prototypes: [N, C, a, a], one per branch.
            roi_branch: [R] branch of each ROI.
            query_terms: ``query_maps`` of the ROIs ([R, C, a, a], [R, patch_channels, a, a]) if already pooled
                from the map; computed from ``rois`` otherwise.
        """
        local_q, patch_q = query_terms if query_terms is not None else self.query_maps(rois)
        return (self.global_relation(rois, prototypes, roi_branch)
                + self.local_relation(local_q, prototypes, roi_branch)
                + self.patch_relation(patch_q, prototypes, roi_branch))

    def global_relation(self, rois: Tensor, prototypes: Tensor, roi_branch: Tensor) -> Tensor:
        q = rois.mean(dim=(2, 3))  # [R, C]
        p = prototypes.mean(dim=(2, 3))[roi_branch]  # [R, C]
        return self.global_logits(self.global_mlp(torch.cat([q, p], dim=1)))

    def local_relation(self, local_q: Tensor, prototypes: Tensor, roi_branch: Tensor) -> Tensor:
        # Depth-wise correlation of the query with the a x a prototype kernel, no padding: one value per channel.
        # Averaged rather than summed over the a*a positions: the same function up to a constant, but this
        # quadratic term then does not dominate the gradients early in training (it made the loss diverge).
        p = self.local_conv(prototypes)[roi_branch]
        corr = local_q * p
        corr = corr.mean(dim=(2, 3)) if self.local_reduce == "mean" else corr.sum(dim=(2, 3))
        return self.local_logits(F.relu(corr))

    def patch_relation(self, patch_q: Tensor, prototypes: Tensor, roi_branch: Tensor) -> Tensor:
        c, b = self.channels, self.patch_in.bias[None, :, None, None]
        x = patch_q + b + F.conv2d(prototypes, self.patch_in.weight[:, c:])[roi_branch]  # = conv(Cat(q, p))
        x = F.avg_pool2d(F.relu(x), kernel_size=3, stride=1)  # a -> a - 2
        x = F.relu(self.patch_mid(x))  # a - 2 -> a - 4
        x = F.relu(self.patch_out(x)).mean(dim=(2, 3))
        return self.patch_logits(x)
