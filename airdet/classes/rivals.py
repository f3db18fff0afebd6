"""Rival classes: two registered classes that claim one object (two people registered apart, two helmets, four
fish) score it about alike, and one of the two is a false positive. Each detection that overlaps a higher-scoring
detection of another class at ``iou`` or more keeps ``factor`` of its score: ranked below the claims no rival
contests, it is still reported (the rival that wins is the wrong one about as often as the right one, so dropping
it, as a cross-class NMS does, loses true objects: docs/experiments.md#rival-classes). Applied to the scores the
user gets (calibrated ones when calibration is on: each class's margin over its own false-alarm level competes),
after the engine, so every engine and profile gives the same."""
from __future__ import annotations

import numpy as np

from .measures import box_iou


def contested(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, iou: float) -> np.ndarray:
    """[D] bool: the detections (boxes [D, 4] XYXY, scores [D], labels [D]) that overlap a higher-scoring detection
    of another class at IoU >= ``iou`` (of two equal scores, the later one is the lower)."""
    n = len(scores)
    if n < 2:
        return np.zeros(n, bool)
    order = np.argsort(-scores, kind="stable")
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n)
    above = rank[None, :] < rank[:, None]  # [i, j]: j scores above i
    other = labels[None, :] != labels[:, None]
    return (above & other & (box_iou(boxes, boxes) >= iou)).any(axis=1)


def rival_scores(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, factor: float, iou: float
                 ) -> np.ndarray:
    """``scores`` [D] with each contested detection's (``contested``) multiplied by ``factor`` (1: unchanged)."""
    if factor >= 1.0 or len(scores) < 2:
        return scores
    return np.where(contested(boxes, scores, labels, iou), scores * np.float32(factor), scores).astype(scores.dtype)


def ranked_with_rivals(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, raw: np.ndarray, factor: float,
                       iou: float, score_threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Detections (boxes [D, 4], scores [D], labels [D], their raw scores [D]) after ``rival_scores``, those still at
    or above ``score_threshold`` by decreasing score (unchanged when ``factor`` is 1)."""
    if factor >= 1.0 or len(scores) < 2:
        return boxes, scores, labels, raw
    scores = rival_scores(boxes, scores, labels, factor, iou)
    order = np.nonzero(scores >= score_threshold)[0]
    order = order[np.argsort(-scores[order], kind="stable")]
    return boxes[order], scores[order], labels[order], raw[order]
