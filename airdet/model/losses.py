"""Loss functions of the 2-way contrastive episodes, pure functions of tensors (no model state).

The trainer sums every ``loss_*`` entry; all weights are 1 as released.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

# Every loss the model returns in training, in logging order.
LOSS_KEYS = ("loss_rpn_cls", "loss_rpn_box", "loss_cls", "loss_box_reg")
# the class-agnostic proposal network's, where the model has one (model.agnostic_rpn)
AGNOSTIC_LOSS_KEYS = ("loss_agnostic_cls", "loss_agnostic_box")


def rpn_objectness_loss(logits: Tensor, labels: Tensor) -> Tensor:
    """Binary cross-entropy over the anchors sampled in all branches (positive and negative ones).

    Args:
        logits: [M] objectness logits of the sampled anchors.
        labels: [M] 1 for foreground, 0 for background (negative-branch anchors are all 0).

    Returns:
        Scalar, the mean over the M sampled anchors (the release sums and divides by 2 x 256).
    """
    if logits.numel() == 0:
        return logits.sum()
    return F.binary_cross_entropy_with_logits(logits, labels.to(logits.dtype))


def select_hard_examples(
    fg_scores: Tensor,
    labels: Tensor,
    query_index: Tensor,
    negative_branch: Tensor,
    max_background: int = 64,
    empty_query_rois: int = 1,
) -> Tensor:
    """ROIs that enter the classification loss, fg : bg : negative of about 1 : 2 : 1 per query.

    Per query image: every foreground ROI; the top-scoring background ROIs of its positive branch, up to
    min(2 x #fg, max_background); and the top-scoring ROIs of its negative branch, up to min(#fg, that number).
    "Top-scoring" means the highest foreground score, i.e. the hardest negatives. A query with no foreground
    ROI counts as having one, so that it still teaches background suppression instead of contributing nothing.
    A query whose every branch is negative (an object-free scene: none of the episode's classes is in it) has no
    foreground to balance against; it gives its ``empty_query_rois`` top-scoring ROIs, the false alarms a robot's
    object-free views would raise.

    Args:
        fg_scores: [R] foreground probability of each ROI (detached; only the ranking matters).
        labels: [R] 1 for foreground, 0 for background.
        query_index: [R] the query image each ROI belongs to.
        negative_branch: [R] True for ROIs of a negative (absent-class) branch.
        max_background: cap on positive-branch background ROIs per query.
        empty_query_rois: ROIs an object-free query gives (1 counts it as a query with one foreground ROI).

    Returns:
        [S] indices into the R ROIs.
    """
    selected = []
    for q in torch.unique(query_index).tolist():
        in_q = query_index == q
        fg = torch.nonzero(in_q & (labels == 1) & ~negative_branch).squeeze(1)
        bg = torch.nonzero(in_q & (labels == 0) & ~negative_branch).squeeze(1)
        neg = torch.nonzero(in_q & negative_branch).squeeze(1)
        n_fg = max(len(fg), 1)
        n_bg = min(2 * n_fg, max_background, len(bg))
        n_neg = min(n_fg, max(n_bg, 1), len(neg))
        if len(fg) == 0 and len(bg) == 0:  # every branch of this query is negative
            n_neg = min(empty_query_rois, len(neg))
        selected.append(fg)
        selected.append(bg[fg_scores[bg].topk(n_bg).indices])
        selected.append(neg[fg_scores[neg].topk(n_neg).indices])
    return torch.cat(selected) if selected else query_index.new_zeros(0)


def relation_classification_loss(logits: Tensor, labels: Tensor) -> Tensor:
    """2-way cross-entropy of the multi-relation classifier.

    Args:
        logits: [S, 2] (background, foreground) logits of the selected ROIs.
        labels: [S] 1 for foreground, 0 otherwise.
    """
    if logits.numel() == 0:
        return logits.sum()
    return F.cross_entropy(logits, labels.long())


def box_regression_loss(deltas: Tensor, targets: Tensor, normalizer: int) -> Tensor:
    """Summed L1 loss on the foreground boxes, divided by the number of sampled boxes.

    Used by both stages: the RPN (positive-branch foreground anchors, normalised by the anchors sampled over all
    branches) and the box branch (foreground ROIs of positive branches, targets encoded with weights 10, 10, 5, 5,
    normalised by the ROIs sampled in positive branches).

    Args:
        deltas: [F, 4] predicted deltas of the foreground anchors or ROIs.
        targets: [F, 4] encoded targets.
        normalizer: number of sampled anchors or ROIs it is divided by.
    """
    return F.l1_loss(deltas, targets, reduction="sum") / max(normalizer, 1)
