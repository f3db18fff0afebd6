"""Box overlaps and score logits, in numpy: what the negatives' and the calibration's rules measure with."""
from __future__ import annotations

import numpy as np


def box_area(x: np.ndarray) -> np.ndarray:
    """Areas of XYXY boxes [A, 4] -> [A] (0 for an inverted box)."""
    return np.clip(x[:, 2] - x[:, 0], 0, None) * np.clip(x[:, 3] - x[:, 1], 0, None)


def _intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection areas of XYXY boxes [A, 4] x [B, 4] -> [A, B]."""
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    return np.clip(rb - lt, 0, None).prod(-1)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of XYXY boxes [A, 4] x [B, 4] -> [A, B]."""
    inter = _intersection(a, b)
    return inter / np.maximum(box_area(a)[:, None] + box_area(b)[None, :] - inter, 1e-9)


def covered(boxes: np.ndarray, regions: np.ndarray, share: float = 0.5) -> np.ndarray:
    """Which XYXY ``boxes`` [D, 4] overlap one of ``regions`` [R, 4] by at least ``share`` of the smaller of the
    two (a part of an object, the object itself, or a box around it) -> [D] bool."""
    if not len(boxes) or not len(regions):
        return np.zeros(len(boxes), dtype=bool)
    smaller = np.minimum(box_area(boxes)[:, None], box_area(regions)[None, :])
    return (_intersection(boxes, regions) >= share * np.maximum(smaller, 1e-9)).any(1)


def logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, np.float64), 1e-4, 1 - 1e-4)
    return np.log(p / (1 - p))


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))

