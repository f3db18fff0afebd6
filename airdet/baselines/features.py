"""Local-feature matching: SIFT keypoints, Lowe's ratio test, RANSAC homography, projected support box."""
from __future__ import annotations

import cv2
import numpy as np

from .base import SupportMatcher


class FeatureMatcher(SupportMatcher):
    """Match each support's SIFT features to the query; a homography found by RANSAC maps the support box into
    the query. Up to ``max_instances`` objects per support: the inliers of a found instance are removed and the
    search repeats. The score is inliers / (inliers + 10), in [0, 1).

    Args:
        ratio: Lowe's ratio-test threshold.
        min_inliers: fewest RANSAC inliers for a detection.
        max_instances: instances searched per support and query.
        max_side: images are downscaled so their long side is at most this before SIFT.
    """

    def __init__(self, ratio: float = 0.75, min_inliers: int = 8, max_instances: int = 3, max_side: int = 800,
                 nms_thresh: float = 0.5, max_dets: int = 100) -> None:
        super().__init__(nms_thresh, max_dets)
        self.ratio, self.min_inliers, self.max_instances, self.max_side = ratio, min_inliers, max_instances, max_side
        self.sift = cv2.SIFT_create()
        self.matcher = cv2.BFMatcher(cv2.NORM_L2)

    def _features(self, gray: np.ndarray, mask: np.ndarray | None = None):
        kps, desc = self.sift.detectAndCompute(gray, mask)
        pts = np.array([k.pt for k in kps], dtype=np.float32).reshape(-1, 2)
        return pts, desc

    def _downscale(self, image: np.ndarray) -> tuple[np.ndarray, float]:
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        s = min(1.0, self.max_side / max(gray.shape))
        if s < 1.0:
            gray = cv2.resize(gray, (round(gray.shape[1] * s), round(gray.shape[0] * s)), interpolation=cv2.INTER_AREA)
        return gray, s

    def encode(self, image: np.ndarray, box: np.ndarray):
        gray, s = self._downscale(image)
        mask = np.zeros(gray.shape, np.uint8)
        x1, y1, x2, y2 = (int(round(v * s)) for v in box)
        mask[y1:y2, x1:x2] = 255
        pts, desc = self._features(gray, mask)
        return pts / s, desc, np.asarray(box, dtype=np.float32)

    def prepare_query(self, image: np.ndarray):
        gray, s = self._downscale(image)
        pts, desc = self._features(gray)
        return pts / s, desc

    def match(self, query, encoded) -> tuple[np.ndarray, np.ndarray]:
        q_pts, q_desc = query
        s_pts, s_desc, box = encoded
        empty = np.zeros((0, 4), np.float32), np.zeros(0, np.float32)
        if q_desc is None or s_desc is None or len(q_desc) < 2 or len(s_desc) < 2:
            return empty
        pairs = self.matcher.knnMatch(s_desc, q_desc, k=2)
        good = [(m.queryIdx, m.trainIdx) for m, n in (p for p in pairs if len(p) == 2) if m.distance < self.ratio * n.distance]
        boxes, scores = [], []
        corners = np.array([[box[0], box[1]], [box[2], box[1]], [box[2], box[3]], [box[0], box[3]]], np.float32)
        for _ in range(self.max_instances):
            if len(good) < self.min_inliers:
                break
            src = s_pts[[g[0] for g in good]].reshape(-1, 1, 2)
            dst = q_pts[[g[1] for g in good]].reshape(-1, 1, 2)
            H, inl = cv2.findHomography(src, dst, cv2.RANSAC, 5.0)
            if H is None or inl is None or int(inl.sum()) < self.min_inliers:
                break
            proj = cv2.perspectiveTransform(corners.reshape(-1, 1, 2), H).reshape(-1, 2)
            x1, y1 = proj.min(0)
            x2, y2 = proj.max(0)
            n = int(inl.sum())
            if np.isfinite(proj).all() and x2 - x1 > 2 and y2 - y1 > 2:
                boxes.append([x1, y1, x2, y2])
                scores.append(n / (n + 10.0))
            good = [g for g, keep in zip(good, inl.ravel()) if not keep]
        if not boxes:
            return empty
        return np.array(boxes, np.float32), np.array(scores, np.float32)
