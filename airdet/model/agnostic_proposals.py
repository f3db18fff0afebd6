"""Class-agnostic proposals (``model.proposals: agnostic``): one proposal network per frame, on the query's own maps,
whatever the number of classes.

The support-guided path fuses the query with each class's kernel before the RPN, so a frame costs one fusion and
one RPN per class. Here the fusion meets one *learned* kernel per level instead of a class's (a generic "object"
kernel: the cross-scale fusion is kept, so small objects keep the stride-8 and res2 evidence SCS adds), and an RPN
of its own scores objectness on it. It is trained on every object of the base classes' training scenes, the
unannotated distractors included (``objects`` of a feature-cache record): in these scenes every object is boxed,
so a foreground classifier learns what is an object, not which classes were annotated (OLN's case against it,
COCO's unannotated objects learnt as background, does not arise).

The proposals then meet the classes once per ROI: ROIs are pooled once, and each is scored by the relation head
against the ``k`` classes whose prototype its descriptor resembles most (``shared_proposals.class_filter``).
"""
from __future__ import annotations

import copy

import torch
from torch import Tensor, nn

from .rpn import SupportGuidedRPN
from .scs import CrossScaleFusion, SingleScaleAttention
from .shared_proposals import Proposals


class AgnosticProposer(nn.Module):
    """Proposals from a query's own maps: the fusion with a learned kernel per level, then its own RPN.

    Args:
        fusion: a fusion module of the model's kind (SCS or A-RPN's attention); this module keeps its own copy.
        rpn: an RPN of the model's architecture; this module keeps its own copy (its ``post_nms_top_n`` is the
            frame's pool of proposals).
        channels: {level: C} of every level ``fusion`` reads.
        pool_size: proposals per image at test time; ``train_pool``: in training (the ROIs the head samples from).
    """

    def __init__(self, fusion: CrossScaleFusion | SingleScaleAttention, rpn: SupportGuidedRPN,
                 channels: dict[str, int], pool_size: int = 300, train_pool: int = 2000) -> None:
        super().__init__()
        self.fusion = copy.deepcopy(fusion)
        self.rpn = copy.deepcopy(rpn)
        self.rpn.post_nms_top_n = {"train": train_pool, "test": pool_size}
        # ones: the fused map starts as the query's own maps (``init_kernels`` sets a better start from data)
        self.kernels = nn.ParameterDict({lv: nn.Parameter(torch.ones(channels[lv])) for lv in fusion.levels})

    @torch.no_grad()
    def init_from(self, fusion: nn.Module, rpn: nn.Module, kernels: dict[str, Tensor] | None = None) -> None:
        """Start from a trained support-guided fusion and RPN, and the kernels {level: [C]} (the mean over many
        classes' kernels is the generic object such a fusion has seen most of)."""
        self.fusion.load_state_dict(fusion.state_dict())
        self.rpn.load_state_dict(rpn.state_dict())
        for lv, k in (kernels or {}).items():
            self.kernels[lv].copy_(k.reshape(-1))

    def fused(self, maps: dict[str, Tensor]) -> list[Tensor]:
        """{level: [B, C, h, w]} -> the RPN's input maps, one per RPN level, [[B, C4, H4, W4]] (+ stride 8)."""
        kernels = {lv: k[None] for lv, k in self.kernels.items()}  # [1, C]: broadcast over the images
        return self.fusion({lv: maps[lv] for lv in self.fusion.levels}, kernels)

    def propose(self, maps: dict[str, Tensor], image_sizes: Tensor) -> Proposals:
        """Inference: {level: [B, C, h, w]}, image_sizes [B, 2] -> ``Proposals`` whose branch is the image."""
        return self.rpn.propose(self.fused(maps), image_sizes)

    def forward(self, maps: dict[str, Tensor], image_sizes: Tensor, object_boxes: list[Tensor]
                ) -> tuple[list[Tensor], dict[str, Tensor]]:
        """Training: per image the proposals [P_i, 4] (detached) and the losses against every object's box
        (per image [n_i, 4] XYXY in resized pixels), ``loss_agnostic_cls`` and ``loss_agnostic_box``."""
        proposals, losses = self.rpn(self.fused(maps), image_sizes, object_boxes)
        return proposals, {"loss_agnostic_cls": losses["loss_rpn_cls"], "loss_agnostic_box": losses["loss_rpn_box"]}


__all__ = ["AgnosticProposer"]
