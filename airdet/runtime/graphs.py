"""AirDet's inference as export-friendly modules: what depends on the query image only, what depends on the image
*and* the registered classes, and what turns a class's support crops into its prototype.

``QueryGraph`` runs once per frame whatever the classes; ``ClassGraph`` takes the class bank's prototype tensors as
inputs, with a dynamic class axis, so adding or removing a class never re-exports anything; ``SupportGraph``
encodes one class's shots (K dynamic), so that registering a class needs no torch; ``NegativesGraph`` scores the
negatives on a frame's detections (``AirDet.score_negatives``), run only where a negative is registered. All compose the
model's own inference stages (``AirDet.query_features`` .. ``RelationROIHeads.postprocess``, written with tensor
operations alone so that a trace keeps them); nothing of the pipeline is restated here, so the exported engine
gives the PyTorch engine's detections.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from ..model.airdet import AirDet
from ..structures import ClassPrototypes, NegativeInputs


def roi_source_names(model: AirDet) -> list[str]:
    """The maps ROIs are pooled from (``AirDet.query_sources``): res5 and the classifier's query-side maps
    (shared pooling; then P4's too with an ROI pyramid), or res4."""
    if model.roi_pooling != "shared":
        return ["roi_res4"]
    names = ["roi_res5", "roi_local", "roi_patch"]
    return names + ["roi_p4", "roi_p4_local", "roi_p4_patch"] if model.pyramid is not None else names


def query_output_names(model: AirDet) -> list[str]:
    """Names of ``QueryGraph``'s outputs: the fusion's levels, then the maps ROIs are pooled from."""
    return [*model.fusion.levels, *roi_source_names(model)]


def class_input_names(model: AirDet) -> list[str]:
    """Names of ``ClassGraph``'s prototype inputs: one RPN kernel [N, C_level] per fusion level, then the ROI
    prototypes [N, C5, a, a]."""
    return [f"kernel_{lv}" for lv in model.fusion.levels] + ["prototypes"]


class QueryGraph(nn.Module):
    """One normalised, padded query [1, 3, H, W] -> the fusion's feature maps and the ROI pooling sources
    (``AirDet.query_sources``), all class-independent, so computed once per frame."""

    def __init__(self, model: AirDet) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch: Tensor) -> tuple[Tensor, ...]:
        m = self.model
        feats = m.backbone(batch)
        return (*[feats[lv] for lv in m.fusion.levels], *m.query_sources(feats["res4"]))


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
        # every branch is of this one image; its maps (batch 1) broadcast to the N branches
        query_index = torch.zeros_like(prototypes[:, 0, 0, 0], dtype=torch.long)
        boxes, scores, branch, _ = m.infer_flat(dict(zip(self.levels, maps)), tuple(sources), image_size[None],
                                                ClassPrototypes(dict(zip(self.levels, kernels)), prototypes),
                                                query_index, score_threshold, chunked=False)
        return boxes, scores, branch


def support_output_names(model: AirDet) -> list[str]:
    """Names of ``SupportGraph``'s outputs: ``class_input_names`` (one class's row of each), then ``shot_kernels``."""
    return [*class_input_names(model), "shot_kernels"]


class SupportGraph(nn.Module):
    """One class's K support crops -> its prototype (``AirDet.encode_supports`` for N = 1, K dynamic).

    Inputs: ``crops`` [K, 3, S, S] RGB in [0, 1], ``boxes`` [K, 4] XYXY in crop pixels. Outputs: the class's row of
    each ``ClassGraph`` prototype input (``kernel_<level>`` [1, C_level], ``prototypes`` [1, C5, a, a]) and
    ``shot_kernels`` [K, C4], each shot's res4 RPN kernel (what ``add_shots``' rule compares).
    """

    def __init__(self, model: AirDet) -> None:
        super().__init__()
        self.model = model

    def forward(self, crops: Tensor, boxes: Tensor) -> tuple[Tensor, ...]:
        p, shots = self.model.encode_shots(crops[None], boxes[None])
        return (*[p.rpn_kernels[lv] for lv in self.model.fusion.levels], p.roi, shots[0])


NEGATIVES_INPUTS = ["boxes", "labels", "prototypes", "negatives", "negative_guards", "negative_slack"]
NEGATIVES_OUTPUTS = ["negative_logits", "class_logits"]


class NegativesGraph(nn.Module):
    """The negatives on one image's detections (``AirDet.score_negatives``; D, N and M dynamic).

    Inputs: the ``QueryGraph``'s ROI sources (``roi_source_names``), then ``boxes`` [D, 4] XYXY in resized pixels,
    ``labels`` [D] int64 (indices into ``prototypes``), ``prototypes`` [N, C5, a, a], ``negatives`` [M, C5, a, a],
    ``negative_guards`` [M] int64 (a class index or -1), ``negative_slack`` [M] float32. Outputs:
    ``negative_logits`` [D] and ``class_logits`` [D].
    """

    def __init__(self, model: AirDet) -> None:
        super().__init__()
        self.model = model

    def forward(self, *inputs: Tensor) -> tuple[Tensor, Tensor]:
        ns = len(roi_source_names(self.model))
        sources, (boxes, labels, prototypes, negatives, guards, slack) = inputs[:ns], inputs[ns:]
        image = torch.zeros_like(labels)
        return self.model.score_negatives(tuple(sources), boxes, image, labels, prototypes,
                                          NegativeInputs(negatives, guards, slack))
