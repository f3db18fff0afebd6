"""What the classical baselines share with the Detector: the class bank, the box checks, the Detections result."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torchvision.ops import batched_nms

from ..defaults import SCORE_THRESHOLD
from ..classes.entries import StoreState
from ..classes.store import ClassStore
from ..images import ImageLike, load_image
from ..structures import Detections, check_box, check_score_threshold


class SupportMatcher:
    """Base class: subclasses implement ``encode(image, box) -> object`` and ``match(query, encoded) -> (boxes,
    scores)``; this class does registration, input checks, per-class NMS and the top-k."""

    def __init__(self, nms_thresh: float = 0.5, max_dets: int = 100) -> None:
        self._bank = ClassStore()
        self.nms_thresh, self.max_dets = nms_thresh, max_dets

    @property
    def classes(self) -> list[str]:
        return self._bank.names

    def add_class(self, name: str, images: Sequence[ImageLike], boxes: Sequence[Sequence[float]],
                  replace: bool = False) -> None:
        self._bank.check_new(name, replace)
        images, boxes = list(images), list(boxes)
        if not images or len(images) != len(boxes):
            raise ValueError(f"class {name!r}: need as many boxes as images, at least one ({len(images)} / {len(boxes)})")
        encoded = []
        for i, (img, box) in enumerate(zip(images, boxes)):
            arr = load_image(img, what=f"class {name!r} support {i}")
            b = check_box(box, arr.shape[0], arr.shape[1], f"class {name!r} support {i}")
            encoded.append(self.encode(arr, b))
        self._bank.add(name, encoded, shots=len(encoded), replace=replace)

    def remove_class(self, name: str) -> None:
        self._bank.remove(name)

    def bank_state(self) -> StoreState:
        """The classes, to put back with ``restore_bank_state`` (``airdet.live``'s all or nothing)."""
        return self._bank.state()

    def restore_bank_state(self, state: StoreState) -> None:
        self._bank.restore(state)

    def detect(self, image: ImageLike, score_threshold: float = SCORE_THRESHOLD) -> Detections:
        check_score_threshold(score_threshold)
        classes = {name: encoded for name, encoded, _ in self._bank.items()}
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
