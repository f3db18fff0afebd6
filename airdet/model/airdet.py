"""AirDet: backbone -> support-guided fusion (SCS) -> RPN -> relation head (multi-relation classifier + PRE),
with prototypes aggregated over shots by GLR. With SCS, GLR and PRE switched off it is the A-RPN baseline.

The model works on *branches*: a branch pairs one query image with one class prototype. Inference on N classes
is N branches of the same image, run as batched tensor ops; a 2-way training episode is two branches per query
(its class, and a class absent from it).
"""
from __future__ import annotations

import contextlib
from collections.abc import Callable

import torch
from torch import Tensor, nn
from torch.profiler import record_function

from ..structures import ClassPrototypes
from .backbones.base import STRIDES, Backbone
from .glr import MeanAggregator, ShotsAggregator
from .roi_heads import RelationROIHeads
from .roi_ops import roi_align_c4
from .rpn import SupportGuidedRPN
from .scs import CrossScaleFusion, SingleScaleAttention
from .transform import ImageTransform


def shot_kernels(feats: dict[str, Tensor], boxes: Tensor, levels: tuple[str, ...], pooler_size: int
                 ) -> dict[str, Tensor]:
    """Each support shot's RPN kernel per level: {level: [N, K, C_level]} from the crops' feature maps
    ({level: [N * K, C, h, w]}) and the boxes in the crops [N, K, 4].

    R_s with Conv and MLP fixed to 1, i.e. the spatial mean of a ROIAlign of the box (reference notes); the class's
    kernel is the mean of its shots' kernels.
    """
    n, k = boxes.shape[:2]
    idx = torch.arange(n * k, device=boxes.device, dtype=boxes.dtype)[:, None]
    rois = torch.cat([idx, boxes.reshape(-1, 4)], dim=1)
    s = pooler_size
    return {level: roi_align_c4(feats[level], rois, (s, s), 1.0 / STRIDES[level])
            .mean(dim=(2, 3)).unflatten(0, (n, k)) for level in levels}


class AirDet(nn.Module):
    """The few-shot detector, assembled from injected parts.

    Args:
        backbone: shared by queries and supports.
        fusion: CrossScaleFusion (SCS) or SingleScaleAttention (A-RPN).
        rpn: the support-guided RPN.
        aggregator: ShotsAggregator (GLR) or MeanAggregator.
        roi_heads: the relation-based head.
        transform: query resizing and normalisation.
        roi_pooling: "per_roi" (the C4 design: ROIAlign 2a x 2a on res4, then res5 on every ROI) or "shared"
            (res5 once over the whole map, then ROIAlign a x a on it: per-ROI cost is only the pooling, which is
            what makes the light presets fast on a CPU).
        pooler_size: a, the side of the ROI features given to the head (7).
        support_pooler_size: side of the support ROIAlign on res2-res4 for the RPN kernels (14 as released).
        branch_chunk, roi_chunk: at inference, run fusion and RPN for this many branches at a time, and pooling and
            head for this many ROIs at a time (0: all at once). Every step is per branch or per ROI, so the detections
            are the same; the temporaries (about 30 MB per class at stride 4, 150 kB per ROI) stop growing with
            the number of classes.
    """

    def __init__(self, backbone: Backbone, fusion: CrossScaleFusion | SingleScaleAttention, rpn: SupportGuidedRPN,
                 aggregator: ShotsAggregator | MeanAggregator, roi_heads: RelationROIHeads,
                 transform: ImageTransform, roi_pooling: str = "per_roi", pooler_size: int = 7,
                 support_pooler_size: int = 14, branch_chunk: int = 0, roi_chunk: int = 0) -> None:
        super().__init__()
        if branch_chunk < 0 or roi_chunk < 0:
            raise ValueError(f"branch_chunk and roi_chunk must be >= 0, got {branch_chunk} and {roi_chunk}")
        self.branch_chunk = branch_chunk
        self.roi_chunk = roi_chunk
        if roi_pooling not in ("per_roi", "shared"):
            raise ValueError(f"roi_pooling must be 'per_roi' or 'shared', got {roi_pooling!r}")
        self.backbone = backbone
        self.fusion = fusion
        self.rpn = rpn
        self.aggregator = aggregator
        self.roi_heads = roi_heads
        self.transform = transform
        self.roi_pooling = roi_pooling
        self.pooler_size = pooler_size
        self.support_pooler_size = support_pooler_size

    def roi_source(self, res4: Tensor) -> Tensor:
        """What ROIs are pooled from: res4 itself (per_roi) or the res5 map computed once (shared)."""
        return res4 if self.roi_pooling == "per_roi" else self.backbone.roi_head(res4)

    def pool(self, source: Tensor, rois: Tensor) -> Tensor:
        """rois: [R, 5] (image index, XYXY in resized pixels) -> ROI features [R, C5, a, a]."""
        a = self.pooler_size
        if self.roi_pooling == "per_roi":
            x = roi_align_c4(source, rois, (2 * a, 2 * a), 1.0 / STRIDES["res4"])
            return self.backbone.roi_head(x)
        return roi_align_c4(source, rois, (a, a), 1.0 / STRIDES["res5"])

    def pool_query_rois(self, res4: Tensor, rois: Tensor) -> tuple[Tensor, tuple[Tensor, Tensor] | None]:
        """rois [R, 5] of the query images -> (ROI features [R, C5, a, a], the classifier's query terms or None).

        With shared pooling, the classifier's query-side 1x1 convs run once on the res5 map and are pooled with the
        features (exact: both maps are linear, see MultiRelationClassifier.query_maps).
        """
        return self.pool_sources(self.query_sources(res4), rois)

    def query_sources(self, res4: Tensor) -> tuple[Tensor, list[int] | None]:
        """What query ROIs are pooled from: res4 (per_roi), or res5 with the classifier's query-side maps
        concatenated on it (shared) and their channel sizes."""
        if self.roi_pooling == "per_roi":
            return res4, None
        res5 = self.backbone.roi_head(res4)
        local, patch = self.roi_heads.classifier.query_maps(res5)
        return torch.cat([res5, local, patch], dim=1), [res5.shape[1], local.shape[1], patch.shape[1]]

    def pool_sources(self, sources: tuple[Tensor, list[int] | None], rois: Tensor
                     ) -> tuple[Tensor, tuple[Tensor, Tensor] | None]:
        """``pool_query_rois`` on ``query_sources`` computed once (inference pools them chunk by chunk)."""
        source, sizes = sources
        if sizes is None:
            return self.pool(source, rois), None
        feats, local_q, patch_q = self.pool(source, rois).split(sizes, dim=1)
        return feats, (local_q, patch_q)

    def encode_supports(self, crops: Tensor, boxes: Tensor,
                        backbone: Callable[[Tensor], dict[str, Tensor]] | None = None) -> ClassPrototypes:
        """Encode K shots of each of N classes into their prototypes.

        Args:
            crops: [N, K, 3, S, S] support crops, RGB in [0, 1].
            boxes: [N, K, 4] the object box in each crop, XYXY in crop pixels.
            backbone: what computes the crops' {"res2", "res3", "res4"} maps from the normalised [N * K, 3, S, S]
                crops (default: this model's backbone; an inference engine may pass its own run of the same one).

        Returns:
            ClassPrototypes with N entries.
        """
        n, k = crops.shape[:2]
        feats = (backbone or self.backbone)(self.transform.normalize(crops.flatten(0, 1)))
        kernels = self.support_kernels(feats, boxes)
        return self.encode_support_features(kernels, feats["res4"], boxes)

    def support_kernels(self, feats: dict[str, Tensor], boxes: Tensor) -> dict[str, Tensor]:
        """Each shot's RPN kernel per fusion level, {level: [N, K, C_level]}; see ``shot_kernels``."""
        return shot_kernels(feats, boxes, self.fusion.levels, self.support_pooler_size)

    def encode_support_features(self, kernels: dict[str, Tensor], res4: Tensor, boxes: Tensor,
                                support_res5_grad: bool = True) -> ClassPrototypes:
        """Prototypes from the shots' kernels ({level: [N, K, C]}, see ``support_kernels``), the crops' res4 maps
        [N * K, C4, h, w] and boxes [N, K, 4]: what a training run over a feature cache starts from.

        ``support_res5_grad=False`` runs res5 on the crops without recording its gradient (res5 still learns from
        the queries; GLR and the rest of the head are unaffected): on a CPU the depth-wise convolutions' backward
        over the K x N crops is most of a cached training step.
        """
        n, k = boxes.shape[:2]
        idx = torch.arange(n * k, device=boxes.device, dtype=boxes.dtype)[:, None]
        rois = torch.cat([idx, boxes.reshape(-1, 4)], dim=1)
        with torch.no_grad() if self.roi_pooling == "shared" and not support_res5_grad else contextlib.nullcontext():
            source = self.roi_source(res4)
        shots = self.pool(source, rois).unflatten(0, (n, k))  # [N, K, C5, a, a]
        # the mean over shots of each shot's kernel (reference notes)
        return ClassPrototypes({lv: kv.mean(dim=1) for lv, kv in kernels.items()}, self.aggregator(shots))

    def forward(self, images: list[Tensor], prototypes: ClassPrototypes, query_index: Tensor, labels: Tensor,
                gt_boxes: list[Tensor] | None = None, score_threshold: float | None = None
                ) -> tuple[list[dict[str, Tensor]], dict[str, Tensor]]:
        """Detect the branches' classes in their query images; with gt_boxes, also return the losses.

        Args:
            images: B query images, each [3, H_i, W_i] RGB in [0, 1].
            prototypes: N prototypes, one per branch.
            query_index: [N] the image of each branch.
            labels: [N] the class label each branch reports in its detections.
            gt_boxes: per branch [n_i, 4] XYXY boxes of the branch's class in its image, in input pixels; an
                empty tensor makes it a negative branch. Required in training mode.
            score_threshold: at inference, keep detections scoring at least this (default: the head's).

        Returns:
            (detections, losses): per image a dict of "boxes" [D, 4] XYXY in input pixels, "scores" [D],
            "labels" [D] (empty list in training); losses keyed ``loss_*`` (empty without gt_boxes).
        """
        if self.training and gt_boxes is None:
            raise ValueError("training mode needs gt_boxes (one tensor per branch)")
        # The named stages show up in torch.profiler traces (benchmarks/speed.py reads them); outside a profiler
        # record_function costs about a microsecond.
        with record_function("airdet.backbone"):
            batch, image_sizes, box_scales = self.transform(images)
            feats = self.backbone(batch)
        return self.forward_features(feats, image_sizes, box_scales, prototypes, query_index, labels, gt_boxes,
                                     score_threshold)

    def forward_features(self, feats: dict[str, Tensor], image_sizes: Tensor, box_scales: Tensor,
                         prototypes: ClassPrototypes, query_index: Tensor, labels: Tensor,
                         gt_boxes: list[Tensor] | None = None, score_threshold: float | None = None
                         ) -> tuple[list[dict[str, Tensor]], dict[str, Tensor]]:
        """``forward`` from the query images' backbone features on: {"res2", "res3", "res4"} -> [B, C, h, w],
        image_sizes [B, 2] (resized h, w), box_scales [B, 4] (resized / input, per XYXY coordinate).

        Training over a feature cache (a frozen backbone) enters here; ``forward`` is the backbone plus this.
        """
        if not self.training and gt_boxes is None and (self.branch_chunk or self.roi_chunk):
            return self.infer_in_chunks(feats, image_sizes, box_scales, prototypes, query_index, labels,
                                        score_threshold), {}
        with record_function("airdet.fusion"):
            fused = self.fusion({lv: feats[lv][query_index] for lv in self.fusion.levels}, prototypes.rpn_kernels)
        gt = None if gt_boxes is None else [g * box_scales[q] for g, q in zip(gt_boxes, query_index.tolist())]
        with record_function("airdet.rpn"):
            proposals, rpn_losses = self.rpn(fused, image_sizes[query_index], gt)
        with record_function("airdet.pooling"):
            boxes, roi_branch, targets = self.roi_heads.select(proposals, gt)
            rois = torch.cat([query_index[roi_branch, None].to(boxes.dtype), boxes], dim=1)
            roi_feats, query_terms = self.pool_query_rois(feats["res4"], rois)
        with record_function("airdet.head"):
            detections, head_losses = self.roi_heads(roi_feats, query_terms, boxes, roi_branch, prototypes.roi,
                                                     query_index, labels, image_sizes, targets, score_threshold)
        for det, scale in zip(detections, box_scales):
            det["boxes"] = det["boxes"] / scale
        return detections, {**rpn_losses, **head_losses}

    def infer_in_chunks(self, feats: dict[str, Tensor], image_sizes: Tensor, box_scales: Tensor,
                        prototypes: ClassPrototypes, query_index: Tensor, labels: Tensor,
                        score_threshold: float | None = None) -> list[dict[str, Tensor]]:
        """``forward_features`` at inference, ``branch_chunk`` branches and ``roi_chunk`` ROIs at a time."""
        n = len(query_index)
        bc = self.branch_chunk or n
        proposals: list[Tensor] = []
        for s in range(0, n, bc):
            qi = query_index[s: s + bc]
            with record_function("airdet.fusion"):
                fused = self.fusion({lv: feats[lv][qi] for lv in self.fusion.levels},
                                    {lv: k[s: s + bc] for lv, k in prototypes.rpn_kernels.items()})
            with record_function("airdet.rpn"):
                proposals += self.rpn(fused, image_sizes[qi])[0]
            del fused
        heads = self.roi_heads
        with record_function("airdet.pooling"):
            boxes, roi_branch, _ = heads.select(proposals, None)
            rois = torch.cat([query_index[roi_branch, None].to(boxes.dtype), boxes], dim=1)
            sources = self.query_sources(feats["res4"])
        rc = self.roi_chunk or max(1, len(rois))
        logits, deltas = [], []
        for s in range(0, len(rois), rc):
            with record_function("airdet.pooling"):
                roi_feats, query_terms = self.pool_sources(sources, rois[s: s + rc])
            with record_function("airdet.head"):
                branch = roi_branch[s: s + rc]
                logits.append(heads.classifier(roi_feats, prototypes.roi, branch, query_terms))
                deltas.append(heads.box_branch(roi_feats, prototypes.roi, branch))
        if not logits:  # no proposal at all (empty or degenerate images)
            logits, deltas = [boxes.new_zeros(0, 2)], [boxes.new_zeros(0, 4)]
        threshold = heads.score_threshold if score_threshold is None else score_threshold
        with record_function("airdet.head"), record_function("airdet.postprocess"):
            detections = heads.postprocess(torch.cat(logits), torch.cat(deltas), boxes, roi_branch, query_index,
                                           labels, image_sizes, threshold)
        for det, scale in zip(detections, box_scales):
            det["boxes"] = det["boxes"] / scale
        return detections

    @torch.no_grad()
    def detect(self, images: list[Tensor], prototypes: ClassPrototypes, batched: bool = True,
               score_threshold: float | None = None) -> list[dict]:
        """Detect all N classes of ``prototypes`` in every image (labels are indices into prototypes).

        Detections score at least ``score_threshold`` (default: the head's configured ``score_threshold``).

        ``batched=False`` runs one class at a time and merges, the reference path that tests compare against.
        """
        b, n = len(images), len(prototypes)
        dev = prototypes.roi.device
        if batched:
            query_index = torch.arange(b, device=dev).repeat_interleave(n)
            labels = torch.arange(n, device=dev).repeat(b)
            return self(images, prototypes.index(labels), query_index, labels, score_threshold=score_threshold)[0]
        per_class = [self(images, prototypes.index([c]), torch.arange(b, device=dev), torch.full((b,), c, device=dev),
                          score_threshold=score_threshold)[0] for c in range(n)]
        merged = []
        for i in range(b):
            dets = [pc[i] for pc in per_class]
            scores = torch.cat([d["scores"] for d in dets])
            top = scores.argsort(descending=True)[: self.roi_heads.detections_per_image]
            merged.append({key: torch.cat([d[key] for d in dets])[top] for key in ("boxes", "scores", "labels")})
        return merged
