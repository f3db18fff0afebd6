"""Support crops by the paper's procedure: context margin, square zero-padding, resize, box rescaled into the crop."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from .dataset import DatasetError, DetectionDataset


def crop_support(image: np.ndarray, box_xyxy: np.ndarray | list[float], size: int = 320,
                 context: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Cut a square support crop centred on the box.

    The square's side is the box's long side plus ``context`` pixels on each end; parts of the square outside the
    image are zero (the release clips to the image and zero-pads to a square, which is the same). It is resized to
    ``size`` x ``size`` with bilinear interpolation.

    Args:
        image: [H, W, 3] uint8 RGB.
        box_xyxy: the object box, XYXY in image pixels.
        size: side of the output crop.
        context: margin in pixels around the box's long side.

    Returns:
        (crop [size, size, 3] uint8, box [4] float32 XYXY in crop pixels).
    """
    x1, y1, x2, y2 = (float(v) for v in box_xyxy)
    side = int(math.ceil(max(x2 - x1, y2 - y1) + 2 * context))
    ox = int(math.floor((x1 + x2) / 2 - side / 2))
    oy = int(math.floor((y1 + y2) / 2 - side / 2))
    h, w = image.shape[:2]
    canvas = np.zeros((side, side, 3), dtype=np.uint8)
    sx0, sy0, sx1, sy1 = max(ox, 0), max(oy, 0), min(ox + side, w), min(oy + side, h)
    canvas[sy0 - oy: sy1 - oy, sx0 - ox: sx1 - ox] = image[sy0:sy1, sx0:sx1]
    crop = np.array(Image.fromarray(canvas).resize((size, size), Image.BILINEAR))
    scale = size / side
    box = np.array([(x1 - ox) * scale, (y1 - oy) * scale, (x2 - ox) * scale, (y2 - oy) * scale], dtype=np.float32)
    return crop, box


def support_tensors(shots: list[tuple[np.ndarray, list[float]]], size: int, context: int
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Crop K (image, box) shots: ([K, 3, S, S] uint8, [K, 4] boxes in crop pixels)."""
    crops, boxes = zip(*(crop_support(img, box, size, context) for img, box in shots))
    return (torch.from_numpy(np.stack(crops)).permute(0, 3, 1, 2).contiguous(),
            torch.from_numpy(np.stack(boxes)))


@dataclass
class SupportShot:
    """One support: an image and the box of the class in it."""

    image_id: int
    box_xyxy: list[float]
    annotation_id: int = -1


class SupportPool:
    """Support candidates per class, drawn from a dataset, never from excluded (query/test) images.

    Args:
        dataset: where supports come from.
        category_ids: classes to draw for.
        exclude_images: image ids that may never provide a support (the test images of the evaluated group).
        min_area: candidate boxes smaller than this are ignored (tiny supports carry little signal).
    """

    def __init__(self, dataset: DetectionDataset, category_ids: list[int], exclude_images: set[int] | None = None,
                 min_area: float = 0.0) -> None:
        self.dataset = dataset
        excluded = exclude_images or set()
        self.candidates: dict[int, list[SupportShot]] = {}
        for c in category_ids:
            self.candidates[c] = [SupportShot(a.image_id, a.bbox_xyxy, a.id)
                                  for a in dataset.annotations_of_category(c)
                                  if a.image_id not in excluded and not a.iscrowd
                                  and a.bbox_xywh[2] * a.bbox_xywh[3] >= min_area]

    def sample(self, category_id: int, k: int, rng: np.random.Generator,
               exclude_images: set[int] | frozenset = frozenset()) -> list[SupportShot]:
        """K shots of a class from K different images (none in ``exclude_images``).

        Raises:
            DatasetError: fewer than K distinct candidate images.
        """
        by_image: dict[int, list[SupportShot]] = {}
        for s in self.candidates.get(category_id, []):
            if s.image_id not in exclude_images:
                by_image.setdefault(s.image_id, []).append(s)
        if len(by_image) < k:
            name = self.dataset.categories.get(category_id, category_id)
            raise DatasetError(f"class {name!r} has {len(by_image)} support candidate images, fewer than K={k}")
        images = sorted(by_image)
        chosen = rng.choice(len(images), size=k, replace=False)
        return [by_image[images[i]][int(rng.integers(len(by_image[images[i]])))] for i in sorted(chosen)]


def load_support_file(path: str | Path) -> tuple[int, list[dict[int, list[SupportShot]]]]:
    """A published support set: ``{"shots": K, "groups": [{"<category_id>": [{"image_id", "bbox_xyxy"}, ...]}]}``."""
    data = json.loads(Path(path).read_text())
    try:
        groups = [{int(c): [SupportShot(int(s["image_id"]), [float(v) for v in s["bbox_xyxy"]]) for s in shots]
                   for c, shots in g.items()} for g in data["groups"]]
        return int(data["shots"]), groups
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{path} is not a support file ({e}); see airdet.data.support.load_support_file") from e
