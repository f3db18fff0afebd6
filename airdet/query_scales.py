"""Detection at more than one query scale, merged per class (numpy; the same for every engine).

At the shipped test scale (short side 480) an object 20 px tall covers one or two cells of the stride-16 RPN map
and a quarter of a stride-32 ROI cell; a query enlarged 1.5x lifted small-object AP several times but lost large
objects (they outgrow the largest anchors and the support crops' scale, docs/results.md). Running both scales and
merging keeps each where it is good: the extra scale contributes only the objects smaller than ``max_box`` (their
side measured at the model's own test scale), then one per-class NMS over all scales' boxes (and the model's part
suppression, so that a part found at one scale does not survive beside its object found at the other).

The scale set is ``QueryScales``; ``ClassRegistry._run`` drives it, so classes, negatives, calibration and the
negatives' offsets all see the same merged detections.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .defaults import DETECTIONS_PER_IMAGE, HEAD_NMS_THRESH

Run = tuple[np.ndarray, np.ndarray, np.ndarray]  # boxes [D, 4] XYXY in input pixels, scores [D], labels [D]
# The config keys an opened detector takes at run time (``ClassRegistry.apply_overrides``, profiles, ``--set`` with
# ``--onnx-dir``): the query scales, which no weight or graph bakes in.
RUNTIME_KEYS = ("model.input.extra_test_sizes", "model.input.extra_test_max_box", "model.input.extra_test_min_box",
                "model.head.rival_factor", "model.head.rival_iou")


@dataclass(frozen=True)
class QueryScales:
    """The model's test scale and the extra ones (``model.input.extra_test_sizes``).

    Args:
        min_size, max_size: the model's own test scale (short side, long-side cap).
        extra: further short sides; each's long-side cap is ``max_size`` scaled alike.
        max_box: an extra scale's detection is kept only if its side sqrt(w * h), in pixels at the model's own
            scale, is under this (0: all are kept).
        nms_thresh: IoU of the per-class NMS over all scales' detections.
        part_suppression: the model's part rule (``model.head.part_suppression``; 0: off) over the merged boxes.
        max_detections: detections kept per image after the merge.
        min_box: an extra scale's detection is kept only if its side, so measured, is at least this (0: all are
            kept): a scale below the model's is there for objects that fill the frame.
        rival_factor, rival_iou: the rival-classes rule over the merged detections (``airdet.classes.rivals``, the
            class registry applies it; factor 1: off).
    """

    min_size: int
    max_size: int
    extra: tuple[int, ...] = ()
    max_box: float = 0.0
    nms_thresh: float = HEAD_NMS_THRESH
    part_suppression: float = 0.0
    max_detections: int = DETECTIONS_PER_IMAGE
    min_box: float = 0.0
    rival_factor: float = 1.0
    rival_iou: float = 0.5

    def __post_init__(self) -> None:
        for s in self.extra:
            if int(s) <= 0:
                raise ValueError(f"extra test sizes must be positive short sides in pixels, got {self.extra}")
        if self.max_box < 0:
            raise ValueError(f"max_box must be >= 0 (0: no limit), got {self.max_box}")
        if self.min_box < 0:
            raise ValueError(f"min_box must be >= 0 (0: no limit), got {self.min_box}")
        if not (0 <= self.rival_factor <= 1 and 0 <= self.rival_iou <= 1):
            raise ValueError(f"rival_factor and rival_iou must be in [0, 1], got {self.rival_factor}, {self.rival_iou}")

    def sizes(self) -> list[tuple[int, int]]:
        """(short side, long-side cap) of each extra scale."""
        return [(int(s), int(round(self.max_size * s / self.min_size))) for s in self.extra]

    def base_factor(self, height: int, width: int) -> float:
        """Resize factor from input pixels to the model's own test scale."""
        return min(self.min_size / min(height, width), self.max_size / max(height, width))


def nms_per_class(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, iou: float) -> np.ndarray:
    """Greedy NMS within each label: indices of the kept boxes, by decreasing score."""
    order = np.argsort(-scores, kind="stable")
    keep = []
    for c in np.unique(labels):
        idx = order[labels[order] == c]
        b = boxes[idx]
        area = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
        alive = np.ones(len(idx), bool)
        for i in range(len(idx)):
            if not alive[i]:
                continue
            keep.append(idx[i])
            rest = np.nonzero(alive[i + 1:])[0] + i + 1
            if not len(rest):
                break
            lt = np.maximum(b[i, :2], b[rest, :2])
            rb = np.minimum(b[i, 2:], b[rest, 2:])
            inter = np.clip(rb - lt, 0, None).prod(-1)
            ov = inter / np.maximum(area[i] + area[rest] - inter, 1e-9)
            alive[rest[ov >= iou]] = False
    keep = np.asarray(keep, np.int64)
    return keep[np.argsort(-scores[keep], kind="stable")]


def drop_parts(boxes: np.ndarray, labels: np.ndarray, part: float) -> np.ndarray:
    """Boxes in score order -> the indices of those not lying ``part`` or more of their area inside an earlier
    (higher-scoring) box of their label (``suppress_parts_and_overlaps``' part rule, one pass)."""
    lt = np.maximum(boxes[:, None, :2], boxes[None, :, :2])
    rb = np.minimum(boxes[:, None, 2:], boxes[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area = np.clip(boxes[:, 2:] - boxes[:, :2], 0, None).prod(-1)
    n = len(boxes)
    earlier = np.tri(n, k=-1, dtype=bool)  # [i, j]: j before i
    inside = inter >= part * area[:, None]
    gone = (earlier & inside & (labels[:, None] == labels[None, :]) & (area[:, None] > 0)).any(axis=1)
    return np.nonzero(~gone)[0]


def merge_scales(runs: list[Run], scales: QueryScales, height: int, width: int) -> Run:
    """One image's detections at the model's scale (``runs[0]``) and each extra scale (``runs[1:]``, in
    ``scales.extra`` order) -> the merged detections, by score."""
    factor = scales.base_factor(height, width)
    limit = scales.max_box / factor if scales.max_box else np.inf  # in input pixels
    floor = scales.min_box / factor
    parts = [runs[0]]
    for b, s, lb in runs[1:]:
        side = np.sqrt(np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None))
        kept = (side < limit) & (side >= floor)
        parts.append((b[kept], s[kept], lb[kept]))
    boxes = np.concatenate([p[0] for p in parts]).astype(np.float32).reshape(-1, 4)
    scores = np.concatenate([p[1] for p in parts]).astype(np.float32)
    labels = np.concatenate([p[2] for p in parts]).astype(np.int64)
    keep = nms_per_class(boxes, scores, labels, scales.nms_thresh)
    if scales.part_suppression and len(keep):
        keep = keep[drop_parts(boxes[keep], labels[keep], scales.part_suppression)]
    keep = keep[: scales.max_detections]
    return boxes[keep], scores[keep], labels[keep]


def runtime_scales(overrides: Sequence[str], scales: QueryScales | None) -> QueryScales:
    """``scales`` after dotted ``overrides`` of ``RUNTIME_KEYS``, each checked by the config schema as ``--set`` is.

    Raises:
        ConfigError: an unknown key (with the nearest valid one), a bad value, or a key outside ``RUNTIME_KEYS``.
    """
    from .config import ConfigError, load_config

    if scales is None:
        raise RuntimeError("this detector has no test scale to change")
    keys = [o.split("=", 1)[0].strip() for o in overrides]
    cfg = load_config(None, list(overrides))  # the schema's own checks: unknown keys, types, ranges
    baked = [k for k in keys if k not in RUNTIME_KEYS]
    if baked:
        raise ConfigError(f"{', '.join(baked)} cannot change on an opened detector: it is part of the model or its "
                          f"exported graphs (give it when the model is built, or export again with it); run-time keys "
                          f"are {', '.join(RUNTIME_KEYS)}")
    i, h = cfg.model.input, cfg.model.head
    values = {"extra": tuple(int(s) for s in i.extra_test_sizes), "max_box": float(i.extra_test_max_box),
              "min_box": float(i.extra_test_min_box), "rival_factor": float(h.rival_factor),
              "rival_iou": float(h.rival_iou)}
    return dataclasses.replace(scales, **{field: values[field] for key, field in zip(RUNTIME_KEYS, values)
                                          if key in keys})
