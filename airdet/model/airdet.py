"""AirDet: backbone -> support-guided fusion (SCS) -> RPN -> relation head (multi-relation classifier + PRE),
with prototypes aggregated over shots by GLR. With SCS, GLR and PRE switched off it is the A-RPN baseline.

The model works on *branches*: a branch pairs one query image with one class prototype. Inference on N classes
is N branches of the same image, run as batched tensor ops; a 2-way training episode is two branches per query
(its class, and a class absent from it).

Inference is one pipeline of stages with tensor contracts, which every engine composes (eager and chunked here,
the compiled backbone and the ONNX graphs in ``airdet.runtime``)::

    query_features   images -> {res2, res3, res4} maps, resized sizes, box scales      (per image)
    fuse             maps x class kernels -> fused map per branch and RPN level       (SCS / A-RPN)
    rpn.propose      fused maps -> proposals [P, 4] and their branch [P]
    query_sources    res4 -> the maps ROIs are pooled from (+ P4 with a pyramid)      (per image)
    pool_query       sources x ROIs -> ROI features (+ the classifier's query terms), each ROI from its level
    roi_heads.score  ROI features x prototypes -> logits [R, 2], deltas [R, 4]
    roi_heads.postprocess  -> boxes, scores, branch, image (threshold, per-class NMS, per-image cap)
    score_negatives  detections x their classes' negatives -> each one's best negative logit and its class's, on its
                     own box (no proposals of their own: a negative costs a few relation-head rows)

``proposals="shared"`` puts one more stage between the RPN and pooling (``shared_proposals``): a frame-wide pool of
boxes pooled once, each scored against the classes a cheap filter picks. ``proposals="agnostic"`` builds that pool
from one class-agnostic RPN per frame instead (``agnostic_proposals``): no per-class fusion or RPN at all. The
three modes' stages after the backbone are ``ProposalModes`` (``proposal_modes``), a part of ``AirDet``.
"""
from __future__ import annotations

import contextlib
from collections.abc import Callable

import torch
from torch import Tensor, nn
from torch.profiler import record_function

from ..config import SharedProposalsConfig
from ..structures import ClassPrototypes, NegativeInputs
from .agnostic_proposals import AgnosticProposer
from .backbones.base import STRIDES, Backbone
from .glr import MeanAggregator, ShotsAggregator
from .roi_heads import RelationROIHeads
from .roi_ops import roi_align_c4
from .roi_pyramid import ROIPyramid, merge_by_index
from .rpn import SupportGuidedRPN
from .scs import CrossScaleFusion, SingleScaleAttention, shot_kernels
from .proposal_modes import ProposalModes
from .roi_heads import split_by_image
from .transform import ImageTransform


class AirDet(ProposalModes, nn.Module):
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
        proposals: "per_class" (the paper's: each class its own proposals), "shared" (one pool per frame from every
            class's RPN) or "agnostic" (one pool per frame from ``agnostic``, no class's fusion or RPN).
        shared: the shared mode's settings (``SharedProposalsConfig`` says what each means).
        pyramid: with shared pooling, a stride-16 level that small ROIs are pooled from (None: all from res5).
        agnostic: the class-agnostic proposal network (trained with the rest when given, on every object's box).
        agnostic_k: in agnostic mode, the classes each pooled box is scored against.
        agnostic_loss_weight: of the agnostic network's losses in training.
        agnostic_guided, agnostic_guided_proposals: the cascade of ``infer_agnostic`` (0: off).
    """

    def __init__(self, backbone: Backbone, fusion: CrossScaleFusion | SingleScaleAttention, rpn: SupportGuidedRPN,
                 aggregator: ShotsAggregator | MeanAggregator, roi_heads: RelationROIHeads,
                 transform: ImageTransform, roi_pooling: str = "per_roi", pooler_size: int = 7,
                 support_pooler_size: int = 14, branch_chunk: int = 0, roi_chunk: int = 0,
                 proposals: str = "per_class", shared: SharedProposalsConfig | None = None,
                 pyramid: ROIPyramid | None = None, agnostic: AgnosticProposer | None = None, agnostic_k: int = 2,
                 agnostic_loss_weight: float = 1.0, agnostic_guided: int = 0,
                 agnostic_guided_proposals: int = 25) -> None:
        super().__init__()
        if proposals not in ("per_class", "shared", "agnostic"):
            raise ValueError(f"proposals must be 'per_class', 'shared' or 'agnostic', got {proposals!r}")
        if proposals == "agnostic" and agnostic is None:
            raise ValueError("proposals='agnostic' needs the class-agnostic proposal network (model.agnostic_rpn: "
                             "true, and weights trained with it)")
        if agnostic_k < 1:
            raise ValueError(f"agnostic_k must be >= 1, got {agnostic_k}")
        self.proposals = proposals
        self.agnostic = agnostic
        self.agnostic_k = agnostic_k
        self.agnostic_loss_weight = agnostic_loss_weight
        if agnostic_guided < 0 or agnostic_guided_proposals < 1:
            raise ValueError(f"agnostic_guided must be >= 0 and agnostic_guided_proposals >= 1, got {agnostic_guided} "
                             f"and {agnostic_guided_proposals}")
        self.agnostic_guided = agnostic_guided
        self.agnostic_guided_proposals = agnostic_guided_proposals
        self.shared = shared if shared is not None else SharedProposalsConfig()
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
        if pyramid is not None and roi_pooling != "shared":
            raise ValueError("an ROI pyramid needs roi_pooling='shared' (it pools from whole maps)")
        self.pyramid = pyramid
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

    def query_features(self, images: list[Tensor], backbone: Callable[[Tensor], dict[str, Tensor]] | None = None,
                       size: tuple[int, int] | None = None) -> tuple[dict[str, Tensor], Tensor, Tensor]:
        """B query images [3, H_i, W_i] RGB in [0, 1] -> ({"res2", "res3", "res4"} -> [B, C, h, w], image_sizes
        [B, 2] (resized h, w), box_scales [B, 4] (resized / input per XYXY coordinate)). ``backbone``: another run
        of this model's backbone (an engine's compiled one); ``size``: the test scale instead of the configured one
        (``ImageTransform``)."""
        with record_function("airdet.backbone"):
            batch, image_sizes, box_scales = self.transform(images, size)
            return (backbone or self.backbone)(batch), image_sizes, box_scales

    def fuse(self, feats: dict[str, Tensor], kernels: dict[str, Tensor], query_index: Tensor | None = None
             ) -> list[Tensor]:
        """The support-guided fusion of each branch: query maps {level: [B, C, h, w]} and kernels {level: [N, C]}
        -> one map per RPN level, [[N, C4, H4, W4]] (+ [N, C3, H3, W3] with a stride-8 level). ``query_index`` [N] picks each branch's image; None broadcasts a single image's maps
        to every branch (no copy of the maps per class)."""
        maps = {lv: feats[lv] if query_index is None else feats[lv][query_index] for lv in self.fusion.levels}
        return self.fusion(maps, kernels)

    def query_sources(self, res4: Tensor) -> tuple[Tensor, ...]:
        """The class-independent maps query ROIs are pooled from, computed once per image: (res4,) with per_roi
        pooling; with shared pooling (res5, local, patch): res5 and the classifier's query-side 1x1 convs on it,
        pooled with the features (exact: both maps are linear, see MultiRelationClassifier.query_maps); with a
        pyramid the same three again at stride 16 (P4 and its query-side maps)."""
        if self.roi_pooling == "per_roi":
            return (res4,)
        res5 = self.backbone.roi_head(res4)
        maps = (res5, *self.roi_heads.classifier.query_maps(res5))
        if self.pyramid is None:
            return maps
        p4 = self.pyramid.fine_map(res4, res5)
        return (*maps, p4, *self.roi_heads.classifier.query_maps(p4))

    def pool_query(self, sources: tuple[Tensor, ...], rois: Tensor) -> tuple[Tensor, tuple[Tensor, Tensor] | None]:
        """``query_sources`` x rois [R, 5] -> (ROI features [R, C5, a, a], the classifier's query terms or None);
        with a pyramid each ROI from the level its size fits (``ROIPyramid.is_fine``)."""
        if len(sources) == 1:
            return self.pool(sources[0], rois), None
        if len(sources) == 3:
            feats, local_q, patch_q = self.pool_level(sources, rois, STRIDES["res5"])
            return feats, (local_q, patch_q)
        fine = self.pyramid.is_fine(rois)
        idx = [(~fine).nonzero().squeeze(1), fine.nonzero().squeeze(1)]
        coarse = self.pool_level(sources[:3], rois[idx[0]], STRIDES["res5"])
        dense = self.pool_level(sources[3:], rois[idx[1]], STRIDES["res4"])
        feats, local_q, patch_q = (merge_by_index([c, d], idx) for c, d in zip(coarse, dense))
        return feats, (local_q, patch_q)

    def pool_level(self, sources: tuple[Tensor, ...], rois: Tensor, stride: int) -> tuple[Tensor, Tensor, Tensor]:
        """(map, local, patch) of one level x rois [R, 5] -> their three a x a poolings."""
        a, scale = self.pooler_size, 1.0 / stride
        if torch.is_grad_enabled() and sources[0].requires_grad:
            # training: one ROIAlign over the maps side by side, so its sparse backward is built once, not thrice
            sizes = [x.shape[1] for x in sources]
            feats, local_q, patch_q = roi_align_c4(torch.cat(sources, dim=1), rois, (a, a), scale).split(sizes, 1)
        else:
            # the same values map by map: no concatenated copy of the maps (ONNX Runtime would copy a split too)
            feats, local_q, patch_q = (roi_align_c4(x, rois, (a, a), scale) for x in sources)
        return feats, local_q, patch_q

    def pool_query_rois(self, res4: Tensor, rois: Tensor) -> tuple[Tensor, tuple[Tensor, Tensor] | None]:
        """``pool_query`` on the sources of res4 [B, C4, h, w]: rois [R, 5] -> (ROI features, query terms)."""
        return self.pool_query(self.query_sources(res4), rois)

    def encode_shots(self, crops: Tensor, boxes: Tensor,
                     backbone: Callable[[Tensor], dict[str, Tensor]] | None = None) -> tuple[ClassPrototypes, Tensor]:
        """Encode K shots of each of N classes: their prototypes, and each shot's res4 RPN kernel (what the rule
        that picks which shots a class keeps compares). The one support encoder: the API, the ONNX support graph
        and ``encode_supports`` all run it.

        Args:
            crops: [N, K, 3, S, S] support crops, RGB in [0, 1].
            boxes: [N, K, 4] the object box in each crop, XYXY in crop pixels.
            backbone: what computes the crops' {"res2", "res3", "res4"} maps from the normalised [N * K, 3, S, S]
                crops (default: this model's backbone; an inference engine may pass its own run of the same one).

        Returns:
            (ClassPrototypes with N entries, shot kernels [N, K, C4]).
        """
        feats = (backbone or self.backbone)(self.transform.normalize(crops.flatten(0, 1)))
        kernels = self.support_kernels(feats, boxes)
        return self.encode_support_features(kernels, feats["res4"], boxes), kernels["res4"]

    def encode_supports(self, crops: Tensor, boxes: Tensor,
                        backbone: Callable[[Tensor], dict[str, Tensor]] | None = None) -> ClassPrototypes:
        """The prototypes of ``encode_shots``: [N, K, 3, S, S] crops and [N, K, 4] boxes -> N classes."""
        return self.encode_shots(crops, boxes, backbone)[0]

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
        # [N, K, C5, a, a]; K as -1: a trace keeps it dynamic (the support graph takes any number of shots)
        shots = self.pool(source, rois).unflatten(0, (n, -1))
        # the mean over shots of each shot's kernel (reference notes)
        return ClassPrototypes({lv: kv.mean(dim=1) for lv, kv in kernels.items()}, self.aggregator(shots))

    def forward(self, images: list[Tensor], prototypes: ClassPrototypes, query_index: Tensor, labels: Tensor,
                gt_boxes: list[Tensor] | None = None, score_threshold: float | None = None,
                object_boxes: list[Tensor] | None = None) -> tuple[list[dict[str, Tensor]], dict[str, Tensor]]:
        """Detect the branches' classes in their query images; with gt_boxes, also return the losses.

        Args:
            images: B query images, each [3, H_i, W_i] RGB in [0, 1].
            prototypes: N prototypes, one per branch.
            query_index: [N] the image of each branch.
            labels: [N] the class label each branch reports in its detections.
            gt_boxes: per branch [n_i, 4] XYXY boxes of the branch's class in its image, in input pixels; an
                empty tensor makes it a negative branch. Required in training mode.
            score_threshold: at inference, keep detections scoring at least this (default: the head's).
            object_boxes: per image [m_i, 4] every object's box (any class), in input pixels: what the class-agnostic
                proposal network trains on. Required in training when the model has one.

        Returns:
            (detections, losses): per image a dict of "boxes" [D, 4] XYXY in input pixels, "scores" [D],
            "labels" [D] (empty list in training); losses keyed ``loss_*`` (empty without gt_boxes).
        """
        if self.training and gt_boxes is None:
            raise ValueError("training mode needs gt_boxes (one tensor per branch)")
        feats, image_sizes, box_scales = self.query_features(images)
        return self.forward_features(feats, image_sizes, box_scales, prototypes, query_index, labels, gt_boxes,
                                     score_threshold, object_boxes)

    def forward_features(self, feats: dict[str, Tensor], image_sizes: Tensor, box_scales: Tensor,
                         prototypes: ClassPrototypes, query_index: Tensor, labels: Tensor,
                         gt_boxes: list[Tensor] | None = None, score_threshold: float | None = None,
                         object_boxes: list[Tensor] | None = None
                         ) -> tuple[list[dict[str, Tensor]], dict[str, Tensor]]:
        """``forward`` from the query images' backbone features on (see ``query_features`` for their shapes).

        Training over a feature cache (a frozen backbone) enters here; ``forward`` is the backbone plus this.
        """
        if not self.training and gt_boxes is None:
            return self.infer(feats, image_sizes, box_scales, prototypes, query_index, labels, score_threshold), {}
        with record_function("airdet.fusion"):
            fused = self.fuse(feats, prototypes.rpn_kernels, query_index)
        gt = None if gt_boxes is None else [g * box_scales[q] for g, q in zip(gt_boxes, query_index.tolist())]
        with record_function("airdet.rpn"):
            proposals, rpn_losses = self.rpn(fused, image_sizes[query_index], gt)
        if self.proposals == "shared":
            proposals = self.share_proposals(proposals, query_index)
        agnostic_losses: dict[str, Tensor] = {}
        if self.agnostic is not None and gt is not None:
            if object_boxes is None or len(object_boxes) != len(image_sizes):
                raise ValueError("the class-agnostic proposal network trains on every object's box: object_boxes "
                                 "needs one [m, 4] tensor per query image (a feature cache built before it lacks "
                                 "them: rebuild the cache)")
            with record_function("airdet.agnostic_rpn"):
                scaled = [o * s for o, s in zip(object_boxes, box_scales)]
                agn, agnostic_losses = self.agnostic(feats, image_sizes, scaled)
            agnostic_losses = {k: v * self.agnostic_loss_weight for k, v in agnostic_losses.items()}
            # every branch also samples its ROIs from its image's agnostic proposals: the boxes agnostic inference
            # shows the head, other objects among them as the natural hard negatives
            proposals = [torch.cat([p, agn[q]]) for p, q in zip(proposals, query_index.tolist())]
        with record_function("airdet.pooling"):
            boxes, roi_branch, targets = self.roi_heads.select(proposals, gt)
            rois = torch.cat([query_index[roi_branch, None].to(boxes.dtype), boxes], dim=1)
            roi_feats, query_terms = self.pool_query_rois(feats["res4"], rois)
        with record_function("airdet.head"):
            detections, head_losses = self.roi_heads(roi_feats, query_terms, boxes, roi_branch, prototypes.roi,
                                                     query_index, labels, image_sizes, targets, score_threshold)
        for det, scale in zip(detections, box_scales):
            det["boxes"] = det["boxes"] / scale
        return detections, {**rpn_losses, **agnostic_losses, **head_losses}

    @staticmethod
    def share_proposals(proposals: list[Tensor], query_index: Tensor) -> list[Tensor]:
        """Training in shared mode: every branch samples its ROIs from the proposals of all branches of its image
        (a 2-way episode's positive prototype then meets the boxes the negative class proposed, the hard negatives
        shared inference shows it), per branch [P_i, 4] -> per branch [sum of its image's P_j, 4]."""
        images = query_index.tolist()
        pooled = {q: torch.cat([p for p, qj in zip(proposals, images) if qj == q]) for q in set(images)}
        return [pooled[q] for q in images]

    def infer(self, feats: dict[str, Tensor], image_sizes: Tensor, box_scales: Tensor, prototypes: ClassPrototypes,
              query_index: Tensor, labels: Tensor, score_threshold: float | None = None,
              negatives: NegativeInputs | None = None) -> list[dict[str, Tensor]]:
        """Inference from backbone features (``query_features``), ``branch_chunk`` branches through fusion and RPN and
        ``roi_chunk`` ROIs through pooling and head at a time (the detections do not depend on the chunks).

        Args as ``forward_features``, and ``negatives`` (labels index ``prototypes``' classes as ``labels`` does).
        Returns per image "boxes" [D, 4] (input pixels), "scores" [D], "labels" [D]; with negatives also
        "negative_logits" and "class_logits" [D] (``score_negatives``).
        """
        with record_function("airdet.pooling"):
            sources = self.query_sources(feats["res4"])
        threshold = self.roi_heads.score_threshold if score_threshold is None else score_threshold
        flat = self.infer_flat(feats, sources, image_sizes, prototypes, query_index, threshold, chunked=True)
        detections = split_by_image(*flat, labels, len(image_sizes))
        if negatives is not None:
            boxes, _, branch, image = flat
            with record_function("airdet.negatives"):
                neg, own = self.score_negatives(sources, boxes, image, labels[branch],
                                                self.class_rois(prototypes, labels), negatives)
            for b, det in enumerate(detections):
                k = (image == b).nonzero().squeeze(1)
                det["negative_logits"], det["class_logits"] = neg[k], own[k]
        for det, scale in zip(detections, box_scales):
            det["boxes"] = det["boxes"] / scale
        return detections

    @staticmethod
    def class_rois(prototypes: ClassPrototypes, labels: Tensor) -> Tensor:
        """The ROI prototype of each class label [L] from the branches' prototypes (one per branch, branch i of
        label ``labels[i]``): [max label + 1, C5, a, a], the class's row at its label."""
        out = prototypes.roi.new_zeros((int(labels.max()) + 1 if len(labels) else 0, *prototypes.roi.shape[1:]))
        out[labels] = prototypes.roi
        return out

    def score_negatives(self, sources: tuple[Tensor, ...], boxes: Tensor, image: Tensor, labels: Tensor,
                        class_rois: Tensor, negatives: NegativeInputs) -> tuple[Tensor, Tensor]:
        """The negatives on the detections themselves: each detection's box [D, 4] (resized pixels, of image [D])
        pooled once and scored by the relation head against its class's ROI prototype (``class_rois`` [N, C5, a, a]
        at ``labels`` [D]) and against every negative that guards that class (``negatives.guards`` == its label or
        -1). No proposal, quota or detection place goes to a negative: it costs one head row per detection it guards,
        and it meets the class on the very box the class was found on, small boxes included.

        Returns:
            negative_logits [D]: the best guarding negative's logit plus its ``slack`` (-inf where none guards);
            class_logits [D]: the class's own logit on the same box. A detection is the negatives' where the first
            is at least the second. Tensor operations only: the ONNX negatives graph traces this method.
        """
        d, m, n = boxes.shape[0], negatives.roi.shape[0], class_rois.shape[0]
        applies = (negatives.guards[None, :] == labels[:, None]) | (negatives.guards[None, :] == -1)  # [D, M]
        pair = applies.nonzero()
        pd, pm = pair[:, 0], pair[:, 1]
        feats, terms = self.pool_query(sources, torch.cat([image[:, None].to(boxes.dtype), boxes], dim=1))
        rows = torch.cat([torch.arange(d, device=boxes.device), pd])  # each box against its class, then the pairs
        protos = torch.cat([class_rois, negatives.roi])
        branch = torch.cat([labels, pm + n])
        logits = self.roi_heads.classifier(feats[rows], protos, branch,
                                           None if terms is None else tuple(t[rows] for t in terms))
        fg = logits[:, 1] - logits[:, 0]  # the foreground logit: softmax over (background, class) is its sigmoid
        best = torch.full((d, m + 1), float("-inf"), dtype=fg.dtype, device=fg.device)  # the extra column: M = 0
        best = best.index_put((pd, pm), fg[d:] + negatives.slack[pm].to(fg.dtype))
        return best.max(dim=1).values, fg[:d]

    @torch.no_grad()
    def detect(self, images: list[Tensor], prototypes: ClassPrototypes, batched: bool = True,
               score_threshold: float | None = None,
               backbone: Callable[[Tensor], dict[str, Tensor]] | None = None,
               size: tuple[int, int] | None = None, negatives: NegativeInputs | None = None) -> list[dict]:
        """Detect all N classes of ``prototypes`` in every image (labels are indices into prototypes).

        Detections score at least ``score_threshold`` (default: the head's configured ``score_threshold``).
        ``backbone`` replaces this model's backbone for the query images (an engine's compiled run of it);
        ``size`` (short side, long-side cap) replaces the configured test scale. ``negatives`` (guards indexing
        the N classes) adds "negative_logits" and "class_logits" [D] to each image's detections
        (``score_negatives``).

        ``batched=False`` runs one class at a time and merges, the reference path that tests compare against.
        """
        b, n = len(images), len(prototypes)
        dev = prototypes.roi.device
        feats, image_sizes, box_scales = self.query_features(images, backbone, size)
        if batched:
            query_index = torch.arange(b, device=dev).repeat_interleave(n)
            labels = torch.arange(n, device=dev).repeat(b)
            return self.infer(feats, image_sizes, box_scales, prototypes.index(labels), query_index, labels,
                              score_threshold, negatives)
        if negatives is not None:
            raise ValueError("negatives are scored on the batched path only")
        per_class = [self.infer(feats, image_sizes, box_scales, prototypes.index([c]), torch.arange(b, device=dev),
                                torch.full((b,), c, device=dev), score_threshold) for c in range(n)]
        merged = []
        for i in range(b):
            dets = [pc[i] for pc in per_class]
            scores = torch.cat([d["scores"] for d in dets])
            top = scores.argsort(descending=True)[: self.roi_heads.detections_per_image]
            merged.append({key: torch.cat([d[key] for d in dets])[top] for key in ("boxes", "scores", "labels")})
        return merged
