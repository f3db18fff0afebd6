"""A COCO file as classes' shots (its categories' first boxes) or as frames of the place to calibrate on (its
images, their objects left out): what ``airdet classes add --from-coco`` and ``calibrate --from-coco`` read."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def coco_shots(coco_json: str | Path, images: str | Path | None = None, shots: int = 5
               ) -> list[tuple[str, list[Path], list[list[float]]]]:
    """(name, image paths, XYXY boxes) of every category of a COCO file, its first ``shots`` non-crowd boxes by
    annotation id, in category-id order. Raises ValueError for a category with no usable box."""
    from ..data.dataset import load_coco

    if shots < 1:
        raise ValueError(f"--shots must be at least 1, got {shots}")
    data = load_coco(coco_json, images)
    seen: dict[str, int] = {}
    for cid, name in sorted(data.categories.items()):
        if name in seen:
            raise ValueError(f"{coco_json}: categories {seen[name]} and {cid} are both named {name!r}; a class bank "
                             "needs one name per class")
        seen[name] = cid
    dropped = ", ".join(f"{n} {why}" for why, n in data.skipped.items())
    plan = []
    for cid, name in sorted(data.categories.items()):
        anns = [a for a in sorted(data.annotations_of_category(cid), key=lambda a: a.id) if not a.iscrowd][:shots]
        if not anns:
            raise ValueError(f"{coco_json}: category {name!r} has no (non-crowd) box to register it from"
                             + (f" (boxes dropped while loading: {dropped})" if dropped else ""))
        plan.append((name, [data.image_path(a.image_id) for a in anns], [list(a.bbox_xyxy) for a in anns]))
    return plan


def evenly(items: list, at_most: int | None) -> list:
    """At most ``at_most`` of ``items`` (None: all), spread evenly from the first to the last, in order."""
    if at_most is None or at_most >= len(items):
        return list(items)
    if at_most < 1:
        raise ValueError(f"at_most must be at least 1, got {at_most}")
    picks = np.linspace(0, len(items) - 1, at_most).round().astype(int) if at_most > 1 else np.array([0])
    return [items[i] for i in picks]


def coco_frames(coco_json: str | Path, images: str | Path | None = None, frames: int | None = None
                ) -> tuple[list[Path], list[list[list[float]]]]:
    """(image paths, each image's XYXY boxes) of a COCO file's images in id order, every box crowd or not (each
    marks an object, not background); ``frames``: at most that many, spread evenly over the file. What
    ``calibrate(background=..., ignore=...)`` takes: frames of the place, their objects left out."""
    from ..data.dataset import load_coco

    data = load_coco(coco_json, images)
    ids = sorted(data.images)
    if not ids:
        raise ValueError(f"{coco_json} holds no image")
    ids = evenly(ids, frames)
    return ([data.image_path(i) for i in ids],
            [[list(a.bbox_xyxy) for a in data.annotations_of_image(i)] for i in ids])

