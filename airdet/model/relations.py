"""Class-agnostic relations (paper Sec. 4.1): spatial relation R_s (eq. 1) and channel relation R_c (eq. 2).

Both are the building blocks of SCS, GLR and PRE. Shapes use N for a batch of feature maps and C for channels.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

NORMS = ("batch", "group")


def norm_layer(kind: str, channels: int, conv_groups: int = 1) -> nn.Module:
    """BatchNorm (as released) or GroupNorm over ``channels``, unit scale and zero shift.

    BatchNorm's statistics here are over whatever shares a forward: the 2 branches of a training episode in SCS, the
    2 classes' prototypes in PRE, the 10 crops in GLR; at inference the running averages stand in for them. GroupNorm
    normalises each map on its own, so training and inference compute the same function. Its groups (gcd with 32)
    never straddle the halves of a grouped conv's output.
    """
    if kind == "batch":
        layer: nn.Module = nn.BatchNorm2d(channels)
    elif kind == "group":
        groups = math.gcd(channels, 32)
        if groups % conv_groups:
            groups = conv_groups
        layer = nn.GroupNorm(groups, channels)
    else:
        raise ValueError(f"norm must be one of {NORMS}, got {kind!r}")
    nn.init.ones_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


def conv_bn_relu(in_channels: int, out_channels: int, kernel_size: int = 1, groups: int = 1,
                 norm: str = "batch") -> nn.Sequential:
    """Conv + norm (BatchNorm as released, or GroupNorm: ``norm_layer``) + ReLU, initialised explicitly (Kaiming
    conv, unit norm)."""
    conv = nn.Conv2d(in_channels, out_channels, kernel_size, padding=kernel_size // 2, groups=groups, bias=False)
    nn.init.kaiming_normal_(conv.weight, mode="fan_out", nonlinearity="relu")
    return nn.Sequential(conv, norm_layer(norm, out_channels, groups), nn.ReLU(inplace=True))


def init_linear(layer: nn.Linear | nn.Conv2d, std: float = 0.01) -> None:
    """Normal(0, std) weights and zero bias, the Fast R-CNN head convention."""
    nn.init.normal_(layer.weight, std=std)
    if layer.bias is not None:
        nn.init.zeros_(layer.bias)


def depthwise_correlate(query: Tensor, kernel: Tensor) -> Tensor:
    """The depth-wise 1x1 correlation ``A (.) k`` of eq. 1.

    Args:
        query: features A, [N, C, H, W].
        kernel: one C-vector per map, [N, C] (or [1, C] to broadcast).

    Returns:
        [N, C, H, W], each channel of A scaled by its kernel entry.
    """
    return query * kernel[:, :, None, None]


class SpatialRelation(nn.Module):
    """Learned spatial relation R_s(A, B) = A (.) MLP(Flatten(Conv(B))) (eq. 1).

    Conv is a ``kernel_size`` conv + BN + ReLU on B, Flatten keeps channels and flattens space, and the MLP maps
    the h*w spatial values of each channel to one scalar, giving a C x 1 x 1 depth-wise kernel. As released, the
    MLP's two linear layers have no nonlinearity between them.

    Args:
        channels: C of A and B.
        spatial_size: h = w of B (7 for the ROI prototype).
        hidden: width of the MLP's hidden layer.
        kernel_size: the Conv's kernel (3 in PRE).
        zero_init: start the kernel at exactly 0 with a learnable path (first layer at unit gain, last layer 0)
            instead of the release's two std-0.01 layers, whose product is ~1e-4 and barely receives gradient.
        norm: the Conv's normalisation, "batch" (as released) or "group" (see ``norm_layer``).
    """

    def __init__(self, channels: int, spatial_size: int, hidden: int, kernel_size: int = 3,
                 zero_init: bool = False, norm: str = "batch") -> None:
        super().__init__()
        self.conv = conv_bn_relu(channels, channels, kernel_size, norm=norm)
        self.mlp = nn.Sequential(nn.Linear(spatial_size * spatial_size, hidden), nn.Linear(hidden, 1))
        # Either way the kernel starts at (or near) 0, so PRE's residual l = p + R_s(p, e) starts as the identity.
        if zero_init:
            init_linear(self.mlp[0], std=(spatial_size * spatial_size) ** -0.5)  # linear layer: unit gain
            init_linear(self.mlp[1], std=0.0)
        else:
            for layer in self.mlp:
                init_linear(layer, std=0.01)

    def kernel(self, support: Tensor) -> Tensor:
        """[N, C, h, w] support features -> [N, C] depth-wise kernels."""
        x = self.conv(support).flatten(2)  # [N, C, h*w]
        return self.mlp(x).squeeze(-1)

    def forward(self, query: Tensor, support: Tensor) -> Tensor:
        """R_s(A=query [N, C, H, W], B=support [N, C, h, w]) -> [N, C, H, W]."""
        return depthwise_correlate(query, self.kernel(support))


class ChannelRelation(nn.Module):
    """Channel relation R_c(A, B) = Conv(Cat(A, B)) + Cat(Conv(A), Conv(B)) (eq. 2).

    The second term is a grouped (groups=2) conv over Cat(A, B): its first half of output channels sees only A, its
    second half only B. Each term is a 1x1 conv + BN + ReLU, as released.

    Args:
        in_channels: channels of A and of B (each).
        out_channels: output channels (even, split between the two halves of the grouped term).
        norm: "batch" (as released) or "group" (see ``norm_layer``).
    """

    def __init__(self, in_channels: int, out_channels: int, norm: str = "batch") -> None:
        super().__init__()
        if out_channels % 2:
            raise ValueError(f"ChannelRelation needs an even out_channels, got {out_channels}")
        self.joint = conv_bn_relu(2 * in_channels, out_channels, norm=norm)
        self.separate = conv_bn_relu(2 * in_channels, out_channels, groups=2, norm=norm)

    def forward(self, a: Tensor, b: Tensor) -> Tensor:
        """A, B: [N, C_in, H, W] -> [N, C_out, H, W]."""
        ab = torch.cat([a, b], dim=1)
        return self.joint(ab) + self.separate(ab)
