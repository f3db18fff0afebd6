"""Base-set preparation as the paper trains: base classes only, tiny boxes dropped, one record per (image, class)."""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

from .dataset import Annotation, DetectionDataset


@dataclass
class QueryRecord:
    """One training query: an image with the boxes of exactly one class (all labelled foreground)."""

    image_id: int
    category_id: int
    boxes_xyxy: list[list[float]]


@dataclass
class PreparationReport:
    """What each step removed, for the log and the docs."""

    steps: list[tuple[str, int, int]] = field(default_factory=list)  # (step, images removed, boxes removed)

    def add(self, step: str, images_removed: int, boxes_removed: int) -> None:
        self.steps.append((step, images_removed, boxes_removed))

    def __str__(self) -> str:
        return "\n".join(f"{s}: -{i} images, -{b} boxes" for s, i, b in self.steps)


def prepare_base_set(dataset: DetectionDataset, base_ids: list[int], min_area: float = 32 * 32,
                     drop_images_with_tiny: bool = False) -> tuple[list[QueryRecord], PreparationReport]:
    """Turn a dataset into single-class training queries over the base classes.

    Args:
        dataset: the full training set.
        base_ids: category ids to keep (the novel ones must never be seen in training).
        min_area: boxes with a smaller area (w x h, pixels) are dropped (32 x 32 in the release).
        drop_images_with_tiny: drop whole images that hold any tiny base box, as the release does, instead of
            only those boxes.

    Returns:
        (records, report): one record per (image, base class) with at least one box left.
    """
    report = PreparationReport()
    base = set(base_ids)
    n_images, n_boxes = len(dataset.images), len(dataset.annotations)
    anns = [a for a in dataset.annotations if a.category_id in base and not a.iscrowd]
    with_base = {a.image_id for a in anns}
    report.add("keep base-class, non-crowd boxes", n_images - len(with_base), n_boxes - len(anns))
    tiny = [a for a in anns if a.bbox_xywh[2] * a.bbox_xywh[3] < min_area]
    if drop_images_with_tiny:
        bad = {a.image_id for a in tiny}
        kept = [a for a in anns if a.image_id not in bad]
    else:
        kept = [a for a in anns if a.bbox_xywh[2] * a.bbox_xywh[3] >= min_area]
    left = {a.image_id for a in kept}
    report.add(f"drop boxes under {min_area:g} px area" + (" (whole images)" if drop_images_with_tiny else ""),
               len(with_base) - len(left), len(anns) - len(kept))
    groups: dict[tuple[int, int], list[Annotation]] = defaultdict(list)
    for a in kept:
        groups[(a.image_id, a.category_id)].append(a)
    records = [QueryRecord(i, c, [a.bbox_xyxy for a in g]) for (i, c), g in sorted(groups.items())]
    report.add(f"split into {len(records)} (image, class) records", 0, 0)
    return records, report
