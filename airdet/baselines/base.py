"""What the classical baselines share with the Detector: a validated, thread-safe class registry."""
from __future__ import annotations

import threading
from collections.abc import Sequence

import numpy as np
import torch
from torchvision.ops import batched_nms

from ..api import _check_box
from ..io import ImageLike, load_image
from ..structures import Detections


class SupportMatcher:
    """Base class: subclasses implement ``encode(image, box) -> object`` and ``match(query, encoded) -> (boxes,
    scores)``; this class does registration, input checks, per-class NMS and the top-k."""

    def __init__(self, nms_thresh: float = 0.5, max_dets: int = 100) -> None:
        self._lock = threading.RLock()
        self._classes: dict[str, list] = {}
        self.nms_thresh, self.max_dets = nms_thresh, max_dets

    @property
    def classes(self) -> list[str]:
        with self._lock:
            return list(self._classes)

    def add_class(self, name: str, images: Sequence[ImageLike], boxes: Sequence[Sequence[float]],
                  replace: bool = False) -> None:
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"class name must be a non-empty string, got {name!r}")
        images, boxes = list(images), list(boxes)
        if not images or len(images) != len(boxes):
            raise ValueError(f"class {name!r}: need as many boxes as images, at least one ({len(images)} / {len(boxes)})")
        encoded = []
        for i, (img, box) in enumerate(zip(images, boxes)):
            arr = load_image(img, what=f"class {name!r} support {i}")
            b = _check_box(box, arr.shape[0], arr.shape[1], f"class {name!r} support {i}")
            encoded.append(self.encode(arr, b))
        with self._lock:
            if name in self._classes and not replace:
                raise ValueError(f"class {name!r} is already registered; pass replace=True to replace it")
            self._classes[name] = encoded

    def remove_class(self, name: str) -> None:
        with self._lock:
            if name not in self._classes:
                raise KeyError(f"no class named {name!r}")
            del self._classes[name]

    def detect(self, image: ImageLike, score_threshold: float = 0.3) -> Detections:
        with self._lock:
            classes = dict(self._classes)
        if not classes:
            raise RuntimeError("no class registered: call add_class first")
        query = self.prepare_query(load_image(image, what="query image"))
        boxes, scores, labels = [], [], []
        for label, shots in enumerate(classes.values()):
            for enc in shots:
                b, s = self.match(query, enc)
                boxes.append(b)
                scores.append(s)
                labels.append(np.full(len(s), label))
        b = torch.as_tensor(np.concatenate(boxes), dtype=torch.float32).reshape(-1, 4)
        s = torch.as_tensor(np.concatenate(scores), dtype=torch.float32)
        lab = torch.as_tensor(np.concatenate(labels), dtype=torch.int64)
        keep = s >= score_threshold
        b, s, lab = b[keep], s[keep], lab[keep]
        keep = batched_nms(b, s, lab, self.nms_thresh)[: self.max_dets]
        return Detections(b[keep].numpy(), s[keep].numpy(), lab[keep].numpy(), list(classes))

    def prepare_query(self, image: np.ndarray):
        return image

    def encode(self, image: np.ndarray, box: np.ndarray):
        raise NotImplementedError

    def match(self, query, encoded) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError
