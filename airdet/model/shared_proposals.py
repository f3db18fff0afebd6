"""Proposals shared by all classes (``model.proposals: shared``): the frame keeps one pool of boxes, pooled once,
and the relation head scores each box against the few classes a cheap filter picks.

The paper's path gives every class its own proposals, each pooled and scored against that class: a frame costs
N x 100 pooled ROIs and head passes. Here each class still proposes through its support-guided RPN, but

1. the pool is the union of every class's best ``quota`` proposals and then the rest by objectness, merged by
   class-agnostic NMS into at most ``pool_size`` boxes per image;
2. each pooled box is scored by the full relation head only against the ``k`` classes whose prototype its pooled
   descriptor resembles most (cosine of spatial means, one [R, C] x [C, N] product), plus the classes whose RPN
   proposed it (a proposal of theirs overlaps it at the NMS threshold);
3. optionally only the ``rpn_classes`` classes whose prototype best matches somewhere in the frame go through
   fusion and the RPN, with one class-agnostic branch (the mean of the classes' kernels) so that a class outside
   them can still be proposed.

Every function is tensor operations only (no ``.tolist()``, no shape arithmetic in Python), so the ONNX class graph
traces the same code; branch ids below 0 mark the class-agnostic branches (one per image, id -1 - image).
"""
from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor
from torchvision.ops import batched_nms, box_iou

from .nms import first_per_group

# Added to the objectness logit of a class's quota proposals, so they enter the pool before any other proposal.
QUOTA_PRIORITY = 1.0e4


class Proposals(NamedTuple):
    """Proposals of many branches: boxes [P, 4] XYXY in resized pixels, branch [P], objectness [P] (logits), and
    rank [P], the position of each within its branch by objectness (0 = best)."""

    boxes: Tensor
    branch: Tensor
    objectness: Tensor
    rank: Tensor


def pool_proposals(proposals: Proposals, image: Tensor, num_images: int, quota: int, candidates: int,
                   pool_size: int, iou_threshold: float) -> tuple[Tensor, Tensor]:
    """The frame's pool: every branch's first ``candidates`` proposals are candidates; class-agnostic NMS per image
    ranks a branch's first ``quota`` before the rest, each group by objectness; the first ``pool_size`` survivors
    of each image are kept.

    Args:
        proposals: as ``Proposals``; image [P] the image of each proposal.

    Returns:
        (candidates [Pc] indices into the proposals, pool [R] indices into the proposals, by priority per image).
    """
    cand = (proposals.rank < candidates).nonzero().squeeze(1)
    priority = proposals.objectness[cand] + (proposals.rank[cand] < quota).to(proposals.objectness.dtype) * QUOTA_PRIORITY
    keep = batched_nms(proposals.boxes[cand], priority, image[cand], iou_threshold)  # by decreasing priority
    keep = keep[first_per_group(image[cand][keep], num_images, pool_size)]
    return cand, cand[keep]


def proposer_pairs(pool_boxes: Tensor, pool_image: Tensor, cand_boxes: Tensor, cand_branch: Tensor,
                   cand_image: Tensor, iou_threshold: float) -> tuple[Tensor, Tensor]:
    """(pooled box, branch) pairs where a candidate of that branch, in the same image, overlaps the box at
    ``iou_threshold`` or more (the box itself, or one the NMS merged into it); class-agnostic branches (id < 0)
    propose no class. Returns (roi [M], branch [M])."""
    hit = ((box_iou(pool_boxes, cand_boxes) >= iou_threshold) & (pool_image[:, None] == cand_image[None])
           & (cand_branch[None] >= 0))
    roi, j = hit.nonzero().unbind(1)
    return roi, cand_branch[j]


def class_filter(roi_descriptors: Tensor, class_descriptors: Tensor, roi_image: Tensor, branch_image: Tensor, k: int,
                 proposed_roi: Tensor, proposed_branch: Tensor) -> tuple[Tensor, Tensor]:
    """The (ROI, branch) pairs the relation head scores: for each ROI the ``k`` branches of its image whose
    descriptor is most like its own (cosine; ties may add a few; ``k`` = 0: none, ``k`` >= N: every branch), plus
    the given proposer pairs.

    Args:
        roi_descriptors: [R, C] (spatial means of the pooled ROI features); class_descriptors: [N, C] (of the
            prototypes); roi_image [R], branch_image [N].
        proposed_roi, proposed_branch: [M] pairs that are always scored (``proposer_pairs``).

    Returns:
        (roi [Q], branch [Q]), ROI-major.
    """
    sim = F.normalize(roi_descriptors, dim=1) @ F.normalize(class_descriptors, dim=1).T  # [R, N]
    same = roi_image[:, None] == branch_image[None, :]
    sim = torch.where(same, sim, torch.full_like(sim, -2.0))  # below any cosine
    above = (sim[:, None, :] > sim[:, :, None]).sum(dim=2)  # [R, N]: how many branches beat this one
    chosen = (same & (above < k)).to(sim.dtype)
    chosen = chosen.index_put((proposed_roi, proposed_branch), torch.ones_like(proposed_roi, dtype=sim.dtype))
    roi, branch = (chosen > 0).nonzero().unbind(1)
    return roi, branch


def rank_classes(query_map: Tensor, class_descriptors: Tensor, query_index: Tensor, keep: int) -> Tensor:
    """Which branches go through fusion and the RPN: per image the ``keep`` whose descriptor best matches some
    location of the query map (the maximum cosine over locations; ties may keep a few more).

    query_map [B, C, h, w]; class_descriptors [N, C]; query_index [N] -> [N] bool.
    """
    q = F.normalize(query_map, dim=1)[query_index]  # [N, C, h, w]
    score = (q * F.normalize(class_descriptors, dim=1)[:, :, None, None]).sum(dim=1).flatten(1).amax(dim=1)
    same = query_index[:, None] == query_index[None, :]
    above = ((score[None, :] > score[:, None]) & same).sum(dim=1)
    return above < keep


def rank_by_rois(roi_descriptors: Tensor, roi_image: Tensor, class_descriptors: Tensor, query_index: Tensor,
                 keep: int) -> Tensor:
    """Which branches also propose through their own fusion and RPN (the agnostic mode's cascade): per image the
    ``keep`` whose descriptor is most like one of the image's pooled boxes (the maximum cosine over them; ties may
    keep a few more). roi_descriptors [R, C], roi_image [R], class_descriptors [N, C], query_index [N] -> [N] bool."""
    sim = F.normalize(class_descriptors, dim=1) @ F.normalize(roi_descriptors, dim=1).T  # [N, R]
    sim = torch.where(query_index[:, None] == roi_image[None, :], sim, torch.full_like(sim, -2.0))
    score = torch.cat([sim, torch.full_like(sim[:, :1], -2.0)], dim=1).amax(dim=1)  # an image with no box: -2
    same = query_index[:, None] == query_index[None, :]
    above = ((score[None, :] > score[:, None]) & same).sum(dim=1)
    return above < keep


def agnostic_kernels(kernels: dict[str, Tensor], query_index: Tensor, num_images: int) -> dict[str, Tensor]:
    """One class-agnostic RPN kernel per image: the mean of its branches' kernels ({level: [N, C]} -> [B, C])."""
    onehot = (query_index[None, :] == torch.arange(num_images, device=query_index.device)[:, None])
    weights = onehot.to(next(iter(kernels.values())).dtype)
    weights = weights / weights.sum(dim=1, keepdim=True).clamp(min=1)
    return {lv: weights @ k for lv, k in kernels.items()}
