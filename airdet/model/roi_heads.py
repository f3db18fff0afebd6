"""Relation-based detection head: ROI sampling, the multi-relation classifier, the box branch, post-processing."""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.profiler import record_function
from torchvision.ops import batched_nms, box_iou

from .box_coding import BalancedSampler, BoxCoder, Matcher, clip_boxes
from .losses import box_regression_loss, relation_classification_loss, select_hard_examples
from .nms import first_per_group
from .pre import BoxBranch
from .relation_head import MultiRelationClassifier


class RelationROIHeads(nn.Module):
    """Scores and refines each branch's proposals against that branch's class prototype.

    Args:
        classifier: the multi-relation classifier.
        box_branch: class-agnostic regression (with or without PRE).
        fg_iou: IoU for a proposal to be foreground in training.
        batch_size_per_image, positive_fraction: ROIs sampled per branch in training.
        bbox_reg_weights: box coder weights (10, 10, 5, 5).
        score_threshold: default minimum score kept at inference (a detect call may pass its own).
        nms_thresh, detections_per_image: inference post-processing.
        max_background: cap on positive-branch background ROIs per query in the classification loss.
        empty_query_rois: ROIs a query with every branch negative (an object-free scene) gives to that loss.
        part_suppression, cross_class_nms: after the per-class NMS (``suppress_parts_and_overlaps``): drop a box
            that has at least this fraction of its area inside a higher-scoring box of its class (a part of the
            object, which IoU-based NMS keeps), and a box whose IoU with a higher-scoring box of another class
            reaches this (one region claimed by several classes keeps the best); 0 turns each off.
        rival_factor, rival_iou: the rival-classes rule (``airdet.classes.rivals``), which the class registry
            applies after the engine; kept here so that an export records it for the torch-free runtime.
    """

    def __init__(self, classifier: MultiRelationClassifier, box_branch: BoxBranch, fg_iou: float,
                 batch_size_per_image: int, positive_fraction: float, bbox_reg_weights: tuple[float, ...],
                 score_threshold: float, nms_thresh: float, detections_per_image: int, max_background: int,
                 part_suppression: float = 0.0, cross_class_nms: float = 0.0, empty_query_rois: int = 1,
                 rival_factor: float = 1.0, rival_iou: float = 0.5) -> None:
        super().__init__()
        self.classifier = classifier
        self.box_branch = box_branch
        self.matcher = Matcher(fg_iou, fg_iou, allow_low_quality_matches=False)
        self.sampler = BalancedSampler(batch_size_per_image, positive_fraction)
        self.box_coder = BoxCoder(weights=tuple(bbox_reg_weights))
        self.score_threshold = score_threshold
        self.nms_thresh = nms_thresh
        self.detections_per_image = detections_per_image
        self.max_background = max_background
        self.empty_query_rois = empty_query_rois
        for name, value in (("part_suppression", part_suppression), ("cross_class_nms", cross_class_nms)):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1] (0: off), got {value}")
        self.part_suppression = part_suppression
        self.cross_class_nms = cross_class_nms
        self.rival_factor, self.rival_iou = float(rival_factor), float(rival_iou)

    def sample(self, proposals: list[Tensor], gt_boxes: list[Tensor]) -> tuple[list[Tensor], Tensor, Tensor]:
        """Training ROIs per branch: proposals plus gt boxes, matched at fg_iou, sampled to a fixed budget.

        Returns (rois per branch, labels [R] 1/0, regression targets [R, 4]).
        """
        rois, labels, targets = [], [], []
        for props, gt in zip(proposals, gt_boxes):
            props = torch.cat([props, gt])
            if gt.numel():
                matched = self.matcher(box_iou(gt, props))
                lab = (matched >= 0).long()
                tgt = self.box_coder.encode_single(gt[matched.clamp(min=0)], props)
            else:
                lab = props.new_zeros(len(props), dtype=torch.long)
                tgt = torch.zeros_like(props)
            pos, neg = self.sampler([lab])
            keep = torch.nonzero(pos[0] | neg[0]).squeeze(1)
            rois.append(props[keep])
            labels.append(lab[keep])
            targets.append(tgt[keep])
        return rois, torch.cat(labels), torch.cat(targets)

    def select(self, proposals: list[Tensor], gt_boxes: list[Tensor] | None = None
               ) -> tuple[Tensor, Tensor, tuple[Tensor, Tensor, Tensor] | None]:
        """The ROIs to pool: every proposal at inference, a sampled budget per branch in training.

        Args:
            proposals: per branch, [P_i, 4] XYXY in resized pixels.
            gt_boxes: per branch gt boxes (empty for negative branches) in training, else None.

        Returns:
            boxes [R, 4] XYXY, roi_branch [R] (the branch of each ROI), and in training the targets
            (labels [R] 1/0, regression targets [R, 4], negative [R] True for ROIs of negative branches), else None.
        """
        targets = None
        if gt_boxes is not None:
            proposals, roi_labels, roi_targets = self.sample(proposals, gt_boxes)
        device = proposals[0].device if proposals else torch.device("cpu")
        counts = torch.tensor([len(p) for p in proposals], device=device)
        roi_branch = torch.repeat_interleave(torch.arange(len(proposals), device=device), counts)
        if gt_boxes is not None:
            negative = torch.tensor([g.numel() == 0 for g in gt_boxes], device=device)[roi_branch]
            targets = (roi_labels, roi_targets, negative)
        return torch.cat(proposals), roi_branch, targets

    def score(self, feats: Tensor, query_terms: tuple[Tensor, Tensor] | None, prototypes: Tensor,
              roi_branch: Tensor) -> tuple[Tensor, Tensor]:
        """The relation head on pooled ROIs: feats [R, C, a, a] (and the classifier's pooled query terms, or None),
        prototypes [N, C, a, a], roi_branch [R] -> class logits [R, 2] and box deltas [R, 4]."""
        return (self.classifier(feats, prototypes, roi_branch, query_terms),
                self.box_branch(feats, prototypes, roi_branch))

    def forward(self, feats: Tensor, query_terms: tuple[Tensor, Tensor] | None, boxes: Tensor, roi_branch: Tensor,
                prototypes: Tensor, query_index: Tensor, labels: Tensor, image_sizes: Tensor,
                targets: tuple[Tensor, Tensor, Tensor] | None = None, score_threshold: float | None = None
                ) -> tuple[list[dict[str, Tensor]], dict]:
        """Classify and regress the pooled ROIs of all branches at once.

        Args:
            feats: [R, C, a, a] ROI features of ``boxes``.
            query_terms: the classifier's query-side maps pooled with them (shared pooling), or None.
            boxes: [R, 4] XYXY in resized pixels; roi_branch: [R] branch of each ROI (from ``select``).
            prototypes: [N, C, a, a], one per branch.
            query_index: [N] image of each branch; labels: [N] class label of each branch.
            image_sizes: [B, 2] resized (h, w) of each image.
            targets: the training targets from ``select``; None at inference.
            score_threshold: keep detections scoring at least this (default: the head's ``score_threshold``).

        Returns:
            (detections per image as dicts of boxes [D, 4] / scores [D] / labels [D], losses).
        """
        logits, deltas = self.score(feats, query_terms, prototypes, roi_branch)
        if targets is not None:
            roi_labels, roi_targets, negative = targets
            return [], self.losses(logits, deltas, roi_labels, roi_targets, query_index[roi_branch], negative)
        threshold = self.score_threshold if score_threshold is None else score_threshold
        with record_function("airdet.postprocess"):
            flat = self.postprocess(logits, deltas, boxes, roi_branch, query_index[roi_branch], image_sizes, threshold)
        return split_by_image(*flat, labels, len(image_sizes)), {}

    def losses(self, logits: Tensor, deltas: Tensor, labels: Tensor, targets: Tensor, roi_query: Tensor,
               negative: Tensor) -> dict[str, Tensor]:
        fg_scores = torch.softmax(logits.detach(), dim=1)[:, 1]
        chosen = select_hard_examples(fg_scores, labels, roi_query, negative, self.max_background,
                                      self.empty_query_rois)
        fg = (labels == 1) & ~negative
        return {
            "loss_cls": relation_classification_loss(logits[chosen], labels[chosen]),
            "loss_box_reg": box_regression_loss(deltas[fg], targets[fg], normalizer=int((~negative).sum())),
        }

    def postprocess(self, logits: Tensor, deltas: Tensor, proposals: Tensor, roi_branch: Tensor, roi_image: Tensor,
                    image_sizes: Tensor, score_threshold: float | Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Scores >= score_threshold, per-class NMS and the top detections of each image, all branches at once.

        Tensor operations only, so the ONNX class graph traces this same method. Thresholding before NMS changes
        nothing above the threshold: a box is only suppressed by a higher-scoring one, and the per-image cap keeps
        the highest scores.

        Args:
            logits, deltas: [R, 2], [R, 4] from ``score``; proposals [R, 4] XYXY in resized pixels.
            roi_branch, roi_image: [R] the branch and the image of each ROI.
            image_sizes: [B, 2] resized (h, w); score_threshold: a float or a 0-d tensor.

        Returns:
            boxes [D, 4], scores [D], branch [D], image [D], by decreasing score, at most ``detections_per_image``
            per image.
        """
        scores = torch.softmax(logits, dim=1)[:, 1]
        boxes = clip_boxes(self.box_coder.decode_single(deltas, proposals), image_sizes[roi_image])
        keep = torch.nonzero(scores >= score_threshold).squeeze(1)
        # Per-class NMS: a branch is one (image, class) pair, so NMS within branches is NMS per class per image;
        # batched_nms returns its survivors by decreasing score.
        keep = keep[batched_nms(boxes[keep], scores[keep], roi_branch[keep], self.nms_thresh)]
        if self.part_suppression or self.cross_class_nms:
            keep = keep[suppress_parts_and_overlaps(boxes[keep], roi_branch[keep], roi_image[keep],
                                                    self.part_suppression, self.cross_class_nms)]
        keep = keep[first_per_group(roi_image[keep], image_sizes.shape[0], self.detections_per_image)]
        return boxes[keep], scores[keep], roi_branch[keep], roi_image[keep]


def suppress_parts_and_overlaps(boxes: Tensor, branch: Tensor, image: Tensor, part: float, cross: float) -> Tensor:
    """Which detections survive, by decreasing score (the order ``batched_nms`` returns): boxes [D, 4] XYXY,
    branch [D] (one image x class pair), image [D] -> indices [D'] in the same order.

    A box goes if an earlier (higher-scoring) box of its branch holds at least ``part`` of its area, or one of
    another branch of its image overlaps it at IoU >= ``cross`` (0 turns a rule off). One pass over the pairs, as
    Fast NMS: a box counts as a suppressor even if it is itself suppressed, which removes a little more than a
    greedy pass would and needs no loop (so it traces to ONNX). D is after the per-class NMS, at most a few
    thousand at the evaluation threshold.
    """
    order = torch.cumsum(torch.ones_like(branch), 0)  # 1..D without a Python length (traceable)
    earlier = order[None, :] < order[:, None]  # [i, j]: j scores higher than i
    lt = torch.maximum(boxes[:, None, :2], boxes[None, :, :2])
    rb = torch.minimum(boxes[:, None, 2:], boxes[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(dim=2)  # [D, D]
    area = (boxes[:, 2:] - boxes[:, :2]).clamp(min=0).prod(dim=1)
    gone = torch.zeros_like(area, dtype=torch.bool)
    if part:
        inside = inter >= part * area[:, None]  # share of box i's own area
        gone = gone | (earlier & inside & (branch[:, None] == branch[None, :]) & (area[:, None] > 0)).any(dim=1)
    if cross:
        iou = inter / (area[:, None] + area[None, :] - inter).clamp(min=1e-9)
        other = (image[:, None] == image[None, :]) & (branch[:, None] != branch[None, :])
        gone = gone | (earlier & other & (iou >= cross)).any(dim=1)
    return (~gone).nonzero().squeeze(1)


def split_by_image(boxes: Tensor, scores: Tensor, branch: Tensor, image: Tensor, labels: Tensor, num_images: int
                   ) -> list[dict[str, Tensor]]:
    """``RelationROIHeads.postprocess``' flat detections -> one dict per image of "boxes" [D, 4], "scores" [D] and
    "labels" [D] (each branch's label in ``labels`` [N]), in score order."""
    out = []
    for b in range(num_images):
        k = (image == b).nonzero().squeeze(1)
        out.append({"boxes": boxes[k], "scores": scores[k], "labels": labels[branch[k]]})
    return out
