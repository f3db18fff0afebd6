"""Support shots drawn from a data set for evaluation and training (the crop itself is ``airdet.images.crop_support``)."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .dataset import DatasetError, DetectionDataset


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
    try:
        data = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: the support file is not valid JSON ({e})") from e
    try:
        groups = [{int(c): [SupportShot(int(s["image_id"]), [float(v) for v in s["bbox_xyxy"]]) for s in shots]
                   for c, shots in g.items()} for g in data["groups"]]
        return int(data["shots"]), groups
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{path} is not a support file ({e}); see airdet.data.support.load_support_file") from e
