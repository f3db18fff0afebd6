"""Multi-scale template matching: normalised cross-correlation of the support crop over scales, peaks, NMS."""
from __future__ import annotations

import cv2
import numpy as np

from .base import SupportMatcher


class TemplateMatcher(SupportMatcher):
    """Slide each support's box crop (grayscale) over the query at several sizes; every local maximum of the
    normalised cross-correlation (``cv2.TM_CCOEFF_NORMED``) is a candidate box scored by its correlation.

    Args:
        sizes: long side of the resized template, in query pixels.
        max_side: queries are downscaled so their long side is at most this (speed); boxes are mapped back.
        peaks_per_map: local maxima kept per (template, size).
    """

    def __init__(self, sizes: tuple[int, ...] = (24, 32, 48, 64, 96, 128, 192, 256), max_side: int = 640,
                 peaks_per_map: int = 10, nms_thresh: float = 0.5, max_dets: int = 100) -> None:
        super().__init__(nms_thresh, max_dets)
        self.sizes, self.max_side, self.peaks_per_map = sizes, max_side, peaks_per_map

    def encode(self, image: np.ndarray, box: np.ndarray) -> np.ndarray:
        x1, y1, x2, y2 = (int(round(v)) for v in box)
        crop = image[y1:max(y2, y1 + 1), x1:max(x2, x1 + 1)]
        return cv2.cvtColor(crop, cv2.COLOR_RGB2GRAY)

    def prepare_query(self, image: np.ndarray) -> tuple[np.ndarray, float]:
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        scale = min(1.0, self.max_side / max(gray.shape))
        if scale < 1.0:
            gray = cv2.resize(gray, (round(gray.shape[1] * scale), round(gray.shape[0] * scale)),
                              interpolation=cv2.INTER_AREA)
        return gray, scale

    def match(self, query: tuple[np.ndarray, float], template: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        gray, scale = query
        h, w = gray.shape
        th, tw = template.shape
        boxes, scores = [], []
        for size in self.sizes:
            f = size / max(th, tw)
            nh, nw = max(4, round(th * f)), max(4, round(tw * f))
            if nh >= h or nw >= w:
                continue
            t = cv2.resize(template, (nw, nh), interpolation=cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR)
            if t.std() < 1e-3:  # a flat template correlates with nothing
                continue
            r = cv2.matchTemplate(gray, t, cv2.TM_CCOEFF_NORMED)
            r = np.nan_to_num(r, nan=-1.0)
            local_max = r >= cv2.dilate(r, np.ones((max(3, nh // 2), max(3, nw // 2)), np.uint8))
            ys, xs = np.nonzero(local_max & (r > 0))
            top = np.argsort(-r[ys, xs])[: self.peaks_per_map]
            for y, x in zip(ys[top], xs[top]):
                boxes.append([x / scale, y / scale, (x + nw) / scale, (y + nh) / scale])
                scores.append(float(r[y, x]))
        return np.array(boxes, dtype=np.float32).reshape(-1, 4), np.array(scores, dtype=np.float32)
