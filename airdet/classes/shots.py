"""Shots: the (image, box) pairs a class is registered from, checked and cut into support crops, and the rule that
picks which shots a class keeps when more are appended than it holds."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..images import ImageLike, crop_support, load_image
from ..structures import check_box
from .entries import as_array


def support_shots(name: str, images: Sequence[ImageLike] | ImageLike, boxes: Sequence[Sequence[float]], size: int,
                  context: int, what: str | None = None, item: str = "support") -> tuple[np.ndarray, np.ndarray]:
    """Validated shots of class ``name`` -> their support crops [K, S, S, 3] uint8 and boxes in crop pixels [K, 4]
    float32. A single image with a single box is accepted too. Messages name the class (``what`` instead, e.g.
    "negatives of 'helmet'") and each ``item`` by its index.

    Raises:
        ValueError: an empty or mismatched support list, a box outside its image or of zero area, an undecodable
            image, naming the class and the shot.
    """
    label = what or f"class {name!r}"
    images, boxes = one_or_many(images, boxes)
    for field, value in (("images", images), ("boxes", boxes)):
        if value is None or isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
            raise ValueError(f"{label}: {field} must be a list (one per support), got {type(value).__name__}")
    images, boxes = list(images), list(boxes)
    if not images:
        raise ValueError(f"{label}: the support list is empty; give at least one image and box")
    if len(images) != len(boxes):
        raise ValueError(f"{label}: {len(images)} images but {len(boxes)} boxes (one box per image)")
    crops, crop_boxes = [], []
    for i, (img, box) in enumerate(zip(images, boxes)):
        arr = load_image(img, what=f"{label} {item} {i}")
        crop, b = crop_support(arr, check_box(box, arr.shape[0], arr.shape[1], f"{label} {item} {i}"),
                               size, context)
        crops.append(crop)
        crop_boxes.append(b)
    return np.stack(crops), np.stack(crop_boxes).astype(np.float32)


def one_or_many(images: Any, boxes: Any) -> tuple[Any, Any]:
    """A single image with a single box -> one-element lists; anything else as it is."""
    if isinstance(images, (str, Path, np.ndarray)) or hasattr(images, "convert"):
        images = [images]
        if len(boxes) == 4 and all(isinstance(v, (int, float, np.number)) for v in boxes):
            boxes = [boxes]
    return images, boxes


def shots_to_keep(kernels: Any, num_old: int, max_shots: int) -> np.ndarray:
    """Which of K shots a class keeps when it would exceed ``max_shots`` (``add_shots``' rule): kernels [K, C] (each
    shot's res4 RPN kernel) of the old shots then the new ones -> sorted indices [max_shots]. Every new shot is
    kept; old shots are dropped one at a time, each time the one whose mean cosine similarity to the other kept
    shots is highest (a near-duplicate view adds least to the prototype)."""
    k = as_array(kernels).astype(np.float64)
    unit = k / np.maximum(np.linalg.norm(k, axis=1, keepdims=True), 1e-12)
    sim = unit @ unit.T
    keep = list(range(len(k)))
    while len(keep) > max_shots:
        sub = sim[np.ix_(keep, keep)]
        mean_other = (sub.sum(1) - sub.diagonal()) / max(len(keep) - 1, 1)
        old = [i for i, j in enumerate(keep) if j < num_old]
        keep.pop(max(old, key=lambda i: float(mean_other[i])))
    return np.asarray(keep, dtype=np.int64)
