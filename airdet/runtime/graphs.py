"""The two halves of AirDet's inference as export-friendly modules: what depends on the query image only, and what
depends on the image *and* the registered classes.

``QueryGraph`` runs once per frame whatever the classes; ``ClassGraph`` takes the class bank's prototype tensors as
inputs, with a dynamic class axis, so adding or removing a class never re-exports anything. Both reuse the model's
own modules (fusion, RPN convs, classifier, box branch, box coder); only the glue between them is written here, with
tensor operations alone (no ``.tolist()``, no per-branch Python lists), because a traced graph keeps tensor
operations and freezes everything else. The proposal and detection selection reproduce ``SupportGuidedRPN``'s and
``RelationROIHeads``' rules exactly (same thresholds, same order of the kept boxes), so the exported engine gives
the PyTorch engine's detections.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.ops import batched_nms, nms, roi_align

from ..model.airdet import AirDet
from ..model.backbones.base import STRIDES
from ..model.rpn import anchor_grid

# A score below every objectness logit: ONNX's NonMaxSuppression drops boxes under its score_threshold input.
_DROPPED, _FLOOR = -3.0e38, -1.0e38


class _BranchNMS(torch.autograd.Function):
    """NMS inside each branch: boxes [N, k, 4], scores [N, k] -> [M, 3] int64 rows (branch, 0, index in branch).

    Exported as one ONNX NonMaxSuppression with the branches as its batch axis. The generic route (torchvision's
    ``batched_nms``, which the exporter writes as one NMS over all N * k boxes offset apart) costs ONNX Runtime
    time quadratic in N * k; per branch it is N times k. Boxes scored ``_DROPPED`` take no part, as in the export.
    """

    @staticmethod
    def forward(ctx, boxes: Tensor, scores: Tensor, iou_threshold: float) -> Tensor:
        rows = []
        for b in range(boxes.shape[0]):
            idx = (scores[b] > _FLOOR).nonzero().squeeze(1)
            keep = idx[nms(boxes[b, idx], scores[b, idx], iou_threshold)]
            rows.append(torch.stack([torch.full_like(keep, b), torch.zeros_like(keep), keep], dim=1))
        return torch.cat(rows)

    @staticmethod
    def symbolic(g, boxes, scores, iou_threshold: float):
        axis = g.op("Constant", value_t=torch.tensor([1], dtype=torch.long))
        return g.op("NonMaxSuppression", boxes, g.op("Unsqueeze", scores, axis),
                    g.op("Constant", value_t=torch.tensor([2 ** 62], dtype=torch.long)),
                    g.op("Constant", value_t=torch.tensor([iou_threshold], dtype=torch.float)),
                    g.op("Constant", value_t=torch.tensor([_FLOOR], dtype=torch.float)))


def roi_source_names(model: AirDet) -> list[str]:
    """The maps ROIs are pooled from: res5 and the classifier's query-side maps (shared pooling), or res4."""
    return ["roi_res5", "roi_local", "roi_patch"] if model.roi_pooling == "shared" else ["roi_res4"]


def query_output_names(model: AirDet) -> list[str]:
    """Names of ``QueryGraph``'s outputs: the fusion's levels, then the maps ROIs are pooled from."""
    return [*model.fusion.levels, *roi_source_names(model)]


def class_input_names(model: AirDet) -> list[str]:
    """Names of ``ClassGraph``'s prototype inputs: one RPN kernel [N, C_level] per fusion level, then the ROI
    prototypes [N, C5, a, a]."""
    return [f"kernel_{lv}" for lv in model.fusion.levels] + ["prototypes"]


class QueryGraph(nn.Module):
    """One normalised, padded query [1, 3, H, W] -> the fusion's feature maps and the ROI pooling sources.

    With shared pooling the sources are res5 and the classifier's query-side 1x1 convs on it (see
    ``AirDet.pool_query_rois``), all class-independent, so computed once; they stay three maps (the eager model
    concatenates them and pools once) because ONNX Runtime copies a split of the pooled ROIs. With per-ROI pooling
    the source is res4 itself.
    """

    def __init__(self, model: AirDet) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch: Tensor) -> tuple[Tensor, ...]:
        m = self.model
        feats = m.backbone(batch)
        if m.roi_pooling == "shared":
            res5 = m.backbone.roi_head(feats["res4"])
            sources = (res5, *m.roi_heads.classifier.query_maps(res5))
        else:
            sources = (feats["res4"],)
        return (*[feats[lv] for lv in m.fusion.levels], *sources)


class ClassGraph(nn.Module):
    """The class-conditioned part for one image and N classes (N dynamic).

    Inputs: the ``QueryGraph`` outputs, ``image_size`` [2] (resized h, w as floats), the prototypes
    (``class_input_names``) and ``score_threshold`` [] (float). Outputs: ``boxes`` [D, 4] XYXY in resized pixels,
    ``scores`` [D], ``labels`` [D] (int64, the class's index in the prototypes), sorted by score, D <= the head's
    ``detections_per_image``.
    """

    def __init__(self, model: AirDet) -> None:
        super().__init__()
        self.model = model
        self.levels = tuple(model.fusion.levels)

    def forward(self, *inputs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        m, nl, ns = self.model, len(self.levels), len(roi_source_names(self.model))
        maps, sources, image_size = inputs[:nl], inputs[nl: nl + ns], inputs[nl + ns]
        kernels = inputs[nl + ns + 1: 2 * nl + ns + 1]
        prototypes, score_threshold = inputs[2 * nl + ns + 1], inputs[2 * nl + ns + 2]
        # Query maps have batch 1 and the kernels N rows: the fusion's depth-wise products broadcast to N branches.
        fused = m.fusion(dict(zip(self.levels, maps)), dict(zip(self.levels, kernels)))
        boxes, roi_branch = self.proposals(fused, image_size)
        rois = torch.cat([torch.zeros_like(boxes[:, :1]), boxes], dim=1)
        feats, query_terms = self.pool(sources, rois)
        heads = m.roi_heads
        logits = heads.classifier(feats, prototypes, roi_branch, query_terms)
        deltas = heads.box_branch(feats, prototypes, roi_branch)
        return self.detections(logits, deltas, boxes, roi_branch, image_size, score_threshold)

    def proposals(self, fused: Tensor, image_size: Tensor) -> tuple[Tensor, Tensor]:
        """``SupportGuidedRPN`` at test time: [N, C4, H, W] -> boxes [P, 4], branch [P], branch-major and by
        objectness within a branch, at most ``post_nms_top_n["test"]`` per branch."""
        rpn = self.model.rpn
        n, _, h, w = fused.shape
        t = F.relu(rpn.conv(fused))
        objectness = rpn.objectness(t).permute(0, 2, 3, 1).reshape(n, -1)
        deltas = rpn.deltas(t).reshape(n, -1, 4, h, w).permute(0, 3, 4, 1, 2).reshape(n, -1, 4)
        anchors = anchor_grid(rpn.base_anchors, rpn.stride, h, w, rpn.anchor_offset)
        # A constant k: the test-time short side (>= 100 px) gives far more anchors than pre_nms_top_n, which the
        # engine checks before it runs the graph.
        k = rpn.pre_nms_top_n["test"]
        scores, idx = objectness.topk(k, dim=1)  # [N, k], descending
        boxes = rpn.box_coder.decode_single(deltas.gather(1, idx[..., None].expand(-1, -1, 4)).reshape(-1, 4),
                                            anchors[idx.reshape(-1)])
        boxes = self.clip(boxes, image_size)
        # remove_small_boxes' rule; a dropped box suppresses nothing, as when it is removed before the NMS
        wh = boxes[:, 2:] - boxes[:, :2]
        small = ((wh[:, 0] < rpn.min_box_size) | (wh[:, 1] < rpn.min_box_size)).reshape(n, k)
        scores = torch.where(small, torch.full_like(scores, _DROPPED), scores)
        selected = _BranchNMS.apply(boxes.reshape(n, k, 4), scores, float(rpn.nms_thresh))
        keep = selected[:, 0] * k + selected[:, 2]
        branch = torch.arange(boxes.shape[0], device=boxes.device) // k
        # The per-branch cap without a loop: survivors marked in the [N, k] score-sorted layout, ranked by a running
        # count along each row; reading the mask row by row gives the eager RPN's order (branch, then score).
        mask = torch.zeros(n * k, dtype=boxes.dtype, device=boxes.device).index_fill(0, keep, 1.0).reshape(n, k)
        rank = torch.cumsum(mask, dim=1) - 1
        chosen = ((mask > 0) & (rank < rpn.post_nms_top_n["test"])).reshape(-1).nonzero().squeeze(1)
        return boxes[chosen], branch[chosen]

    def pool(self, sources: tuple[Tensor, ...], rois: Tensor) -> tuple[Tensor, tuple[Tensor, Tensor] | None]:
        """``AirDet.pool_query_rois`` on the precomputed sources (ROIAlign as ``roi_align_c4`` at inference)."""
        m, a = self.model, self.model.pooler_size
        if m.roi_pooling == "per_roi":
            x = roi_align(sources[0], rois, (2 * a, 2 * a), 1.0 / STRIDES["res4"], sampling_ratio=0, aligned=True)
            return m.backbone.roi_head(x), None
        feats, local_q, patch_q = (roi_align(x, rois, (a, a), 1.0 / STRIDES["res5"], sampling_ratio=0, aligned=True)
                                   for x in sources)
        return feats, (local_q, patch_q)

    def detections(self, logits: Tensor, deltas: Tensor, proposals: Tensor, roi_branch: Tensor, image_size: Tensor,
                   score_threshold: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``RelationROIHeads.postprocess`` for one image: threshold, per-class NMS, the top detections."""
        heads = self.model.roi_heads
        scores = torch.softmax(logits, dim=1)[:, 1]
        boxes = self.clip(heads.box_coder.decode_single(deltas, proposals), image_size)
        keep = (scores >= score_threshold).nonzero().squeeze(1)
        # batched_nms returns its survivors by decreasing score, so the first ones are the image's top detections
        keep = keep[batched_nms(boxes[keep], scores[keep], roi_branch[keep], heads.nms_thresh)]
        keep = keep[: heads.detections_per_image]
        return boxes[keep], scores[keep], roi_branch[keep]

    @staticmethod
    def clip(boxes: Tensor, image_size: Tensor) -> Tensor:
        """Clip XYXY boxes [M, 4] to the resized image (image_size [2] = h, w)."""
        upper = torch.stack([image_size[1], image_size[0], image_size[1], image_size[0]])[None]
        return torch.minimum(boxes.clamp(min=0), upper)
