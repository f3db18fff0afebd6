"""Shots aggregation: GLR, the global-local relation (paper Sec. 4.3, eq. 3-5), and A-RPN's mean of shots."""
from __future__ import annotations

import torch
from torch import Tensor, nn

from .relations import ChannelRelation, conv_bn_relu, init_linear


class MeanAggregator(nn.Module):
    """A-RPN's prototype: the plain mean of the shots."""

    def forward(self, shots: Tensor) -> Tensor:
        """shots: [N, K, C, h, w] -> [N, C, h, w]."""
        return shots.mean(dim=1)


class ShotsAggregator(nn.Module):
    """GLR: e = sum_i phi(s_i) * M_i, with M_i = SoftMax_i(MLP(f_i)) and f_i = R_c(Conv(phi(s_i)), mean_j Conv(phi(s_j))).

    The softmax runs over the shots at each spatial position, so with one shot the weight is 1 and GLR returns
    that shot unchanged.

    Args:
        channels: C of the support ROI features phi(s).
        conv_channels: output of the 1x1 Conv applied to each shot (2048 in the release).
        relation_channels: output of R_c (1024 in the release).
        mlp_channels: hidden width of the per-location MLP (1024 in the release).
        zero_init: start as the exact mean of the shots with a learnable path (Kaiming first layer, zero last
            layer) instead of the release's two std-0.01 layers, whose logits barely move (weights stay ~1/K).
        logit_relu: a ReLU on the MLP's output before the softmax, as released (it clips every negative logit
            to 0, so a shot can be weighted down only relative to others' positive logits); off by default.
        norm: its convs' normalisation, "batch" (as released) or "group" (``relations.norm_layer``).
    """

    def __init__(self, channels: int, conv_channels: int, relation_channels: int, mlp_channels: int,
                 zero_init: bool = False, logit_relu: bool = False, norm: str = "batch") -> None:
        super().__init__()
        self.logit_relu = logit_relu
        self.conv = conv_bn_relu(channels, conv_channels, norm=norm)
        self.relation = ChannelRelation(conv_channels, relation_channels, norm)
        self.mlp = nn.Sequential(
            nn.Conv2d(relation_channels, mlp_channels, 1), nn.ReLU(inplace=True), nn.Conv2d(mlp_channels, 1, 1)
        )
        if zero_init:
            nn.init.kaiming_normal_(self.mlp[0].weight, nonlinearity="relu")
            nn.init.zeros_(self.mlp[0].bias)
            init_linear(self.mlp[2], std=0.0)
        else:
            init_linear(self.mlp[0], std=0.01)
            init_linear(self.mlp[2], std=0.01)

    def shot_weights(self, shots: Tensor) -> Tensor:
        """Confidence maps M: [N, K, C, h, w] -> [N, K, 1, h, w], summing to 1 over K."""
        n = shots.shape[0]  # K as -1 below: a trace keeps it dynamic (the support graph takes any number of shots)
        x = self.conv(shots.flatten(0, 1)).unflatten(0, (n, -1))  # [N, K, C', h, w]
        mean = x.mean(dim=1, keepdim=True).expand_as(x)
        f = self.relation(x.flatten(0, 1), mean.flatten(0, 1))  # [N*K, C_r, h, w]
        logits = self.mlp(f).unflatten(0, (n, -1))  # [N, K, 1, h, w]
        if self.logit_relu:
            logits = torch.relu(logits)
        return torch.softmax(logits, dim=1)

    def forward(self, shots: Tensor) -> Tensor:
        """shots: [N, K, C, h, w] support ROI features -> prototypes [N, C, h, w]."""
        return (self.shot_weights(shots) * shots).sum(dim=1)
