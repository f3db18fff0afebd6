"""The box-regression branch, with PRE, the prototype relation embedding (paper Sec. 4.4, eq. 6)."""
from __future__ import annotations

from torch import Tensor, nn

from .relations import SpatialRelation, depthwise_correlate, init_linear


class PrototypeRelationEmbedding(nn.Module):
    """PRE: l = p + R_s(p, e), a residual that embeds the class prototype e into each proposal feature p.

    Args:
        channels: C of proposal features and prototype.
        spatial_size: a, the prototype's side (7).
        hidden: the R_s MLP's hidden width (2048 in the release).
        zero_init: start exactly at the identity with a learnable path (see SpatialRelation).
        norm: "batch" (as released) or "group" (``relations.norm_layer``).
    """

    def __init__(self, channels: int, spatial_size: int, hidden: int, zero_init: bool = False,
                 norm: str = "batch") -> None:
        super().__init__()
        self.relation = SpatialRelation(channels, spatial_size, hidden, kernel_size=3, zero_init=zero_init, norm=norm)

    def kernel(self, prototypes: Tensor) -> Tensor:
        """[N, C, a, a] prototypes -> [N, C] depth-wise kernels (computed once per class, not per ROI)."""
        return self.relation.kernel(prototypes)

    def forward(self, rois: Tensor, kernels: Tensor) -> Tensor:
        """rois: [R, C, a, a]; kernels: [R, C], the kernel of each ROI's class -> [R, C, a, a]."""
        return rois + depthwise_correlate(rois, kernels)


class BoxBranch(nn.Module):
    """Class-agnostic box regression: optional PRE, then Faster R-CNN's MLP to 4 deltas.

    Args:
        channels, spatial_size: shape of the ROI features, C x a x a.
        hidden: MLP width (1024 in the release).
        pre: PRE, or None to switch it off (plain regression, as in A-RPN). Built outside, so that the MLP below
            draws the same initial weights with and without it.
    """

    def __init__(self, channels: int, spatial_size: int, hidden: int,
                 pre: PrototypeRelationEmbedding | None = None) -> None:
        super().__init__()
        self.pre = pre
        self.mlp = nn.Sequential(
            nn.Flatten(1),
            nn.Linear(channels * spatial_size * spatial_size, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, hidden),
            nn.ReLU(inplace=True),
        )
        self.deltas = nn.Linear(hidden, 4)
        init_linear(self.mlp[1], std=0.01)
        init_linear(self.mlp[3], std=0.01)
        init_linear(self.deltas, std=0.001)

    def forward(self, rois: Tensor, prototypes: Tensor, roi_branch: Tensor) -> Tensor:
        """rois: [R, C, a, a]; prototypes: [N, C, a, a] per branch; roi_branch: [R] -> deltas [R, 4]."""
        x = rois
        if self.pre is not None:
            x = self.pre(rois, self.pre.kernel(prototypes)[roi_branch])
        return self.deltas(self.mlp(x))
