"""An in-memory detection dataset (COCO semantics) with validation that counts what it skips.

Every loader (COCO, VOC, LVIS, the synthetic benchmark) produces a ``DetectionDataset``; the evaluator, the base-set
preparation and the episode sampler only see this type.
"""
from __future__ import annotations

import json
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path


class DatasetError(ValueError):
    """Input data that cannot be used as given (the message names the file, image or annotation)."""


@dataclass
class ImageRecord:
    id: int
    file_name: str
    width: int
    height: int


@dataclass
class Annotation:
    """One box. ``bbox_xywh`` is COCO's [x, y, width, height] in pixels."""

    id: int
    image_id: int
    category_id: int
    bbox_xywh: list[float]
    area: float = 0.0
    iscrowd: int = 0

    @property
    def bbox_xyxy(self) -> list[float]:
        x, y, w, h = self.bbox_xywh
        return [x, y, x + w, y + h]


@dataclass
class DetectionDataset:
    """Images, boxes and categories, plus the image folder and a count of what loading skipped and why.

    Attributes:
        images: image id -> record.
        annotations: all boxes.
        categories: category id -> name.
        image_root: folder that ``file_name`` is relative to.
        skipped: reason -> count (e.g. "zero-area box", "missing image file"), reported by the evaluator.
    """

    images: dict[int, ImageRecord]
    annotations: list[Annotation]
    categories: dict[int, str]
    image_root: Path
    skipped: Counter = field(default_factory=Counter)
    name: str = "dataset"

    def __post_init__(self) -> None:
        self._by_image: dict[int, list[Annotation]] = defaultdict(list)
        self._by_category: dict[int, list[Annotation]] = defaultdict(list)
        for a in self.annotations:
            self._by_image[a.image_id].append(a)
            self._by_category[a.category_id].append(a)

    def image_path(self, image_id: int) -> Path:
        return self.image_root / self.images[image_id].file_name

    def annotations_of_image(self, image_id: int) -> list[Annotation]:
        return self._by_image.get(image_id, [])

    def annotations_of_category(self, category_id: int) -> list[Annotation]:
        return self._by_category.get(category_id, [])

    def category_id(self, name: str) -> int:
        for cid, n in self.categories.items():
            if n == name:
                return cid
        raise DatasetError(f"{self.name}: no category named {name!r}")

    def subset(self, image_ids: set[int] | None = None, category_ids: set[int] | None = None,
               name: str | None = None) -> DetectionDataset:
        """A view with only these images and/or categories (annotations filtered accordingly)."""
        images = {i: r for i, r in self.images.items() if image_ids is None or i in image_ids}
        cats = {c: n for c, n in self.categories.items() if category_ids is None or c in category_ids}
        anns = [a for a in self.annotations if a.image_id in images and a.category_id in cats]
        return DetectionDataset(images, anns, cats, self.image_root, Counter(self.skipped), name or self.name)

    def to_coco_dict(self) -> dict:
        """The COCO ground-truth dict pycocotools expects."""
        return {
            "images": [{"id": r.id, "file_name": r.file_name, "width": r.width, "height": r.height}
                       for r in self.images.values()],
            "annotations": [{"id": a.id, "image_id": a.image_id, "category_id": a.category_id,
                             "bbox": list(a.bbox_xywh), "area": a.area or a.bbox_xywh[2] * a.bbox_xywh[3],
                             "iscrowd": a.iscrowd} for a in self.annotations],
            "categories": [{"id": c, "name": n} for c, n in self.categories.items()],
        }


def validate_annotations(images: dict[int, ImageRecord], raw: list[dict], categories: dict[int, str],
                         source: str, skipped: Counter, clip_tolerance: float = 1.0) -> list[Annotation]:
    """Check COCO-style annotation dicts and turn them into Annotations.

    Unknown category or image ids are errors (the file is inconsistent). Zero-area boxes, and boxes that lie
    outside their image by more than ``clip_tolerance`` pixels, are skipped and counted; boxes that stick out by
    less are clipped (rounding in converters commonly produces those).
    """
    out = []
    for a in raw:
        aid = a.get("id")
        if a.get("category_id") not in categories:
            raise DatasetError(f"{source}: annotation {aid} has unknown category id {a.get('category_id')!r}")
        if a.get("image_id") not in images:
            raise DatasetError(f"{source}: annotation {aid} refers to unknown image id {a.get('image_id')!r}")
        bbox = a.get("bbox")
        if not isinstance(bbox, (list, tuple)) or len(bbox) != 4:
            raise DatasetError(f"{source}: annotation {aid} has no [x, y, w, h] bbox (got {bbox!r})")
        try:
            x, y, w, h = (float(v) for v in bbox)
            int(aid)
        except (TypeError, ValueError):
            raise DatasetError(f"{source}: annotation {aid!r} needs a whole-number id and 4 numbers in its bbox "
                               f"(got {bbox!r})") from None
        img = images[a["image_id"]]
        if w <= 0 or h <= 0:
            skipped["zero-area box"] += 1
            continue
        t = clip_tolerance
        if x < -t or y < -t or x + w > img.width + t or y + h > img.height + t:
            skipped["box outside its image"] += 1
            continue
        x1, y1 = max(x, 0.0), max(y, 0.0)
        x2, y2 = min(x + w, float(img.width)), min(y + h, float(img.height))
        out.append(Annotation(int(aid), int(a["image_id"]), int(a["category_id"]), [x1, y1, x2 - x1, y2 - y1],
                              float(a.get("area") or (x2 - x1) * (y2 - y1)), int(a.get("iscrowd", 0))))
    return out


def check_image_files(images: dict[int, ImageRecord], root: Path, source: str, skipped: Counter,
                      missing: str = "error", allow_outside: bool = False) -> dict[int, ImageRecord]:
    """Drop (``missing="skip"``, counted) or refuse (``"error"``) images whose file does not exist; refuse a
    ``file_name`` that leaves ``root`` (absolute, or through ``..`` or a link) unless ``allow_outside``."""
    if not allow_outside:
        base = root.resolve()
        for r in images.values():
            target = (root / r.file_name).resolve()
            if Path(r.file_name).is_absolute() or (target != base and base not in target.parents):
                raise DatasetError(f"{source}: image {r.id}'s file_name {r.file_name!r} leaves the image folder "
                                   f"{root}; refused (pass allow_outside=True, or --allow-outside-images, to "
                                   "read it)")
    absent = [r for r in images.values() if not (root / r.file_name).is_file()]
    if absent and missing == "error":
        names = ", ".join(r.file_name for r in absent[:3])
        raise DatasetError(f"{source}: {len(absent)} image files missing under {root} (e.g. {names}); "
                           f"pass missing='skip' to evaluate without them")
    if absent:
        skipped["missing image file"] += len(absent)
    return {i: r for i, r in images.items() if r not in absent}


def read_json(path: Path, what: str = "annotation file") -> dict:
    """Parse a JSON file; a missing or malformed file gets an error naming it."""
    if not path.is_file():
        raise FileNotFoundError(f"no {what} at {path}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path} is not valid JSON ({e})") from e


def load_coco(json_path: str | Path, image_root: str | Path | None = None, missing: str = "error",
              name: str | None = None, allow_outside: bool = False) -> DetectionDataset:
    """Read a COCO-format detection JSON.

    Args:
        json_path: the annotation file.
        image_root: folder of the images (default: the JSON's folder).
        missing: "error" (default) or "skip" for images whose file is absent.
        name: a label for messages and reports.
        allow_outside: read images whose ``file_name`` leaves ``image_root`` (refused by default).

    Raises:
        FileNotFoundError, DatasetError: unreadable JSON, unknown ids, missing files (with ``missing="error"``), a
            ``file_name`` outside ``image_root``.
    """
    json_path = Path(json_path)
    data = read_json(json_path)
    for key in ("images", "annotations", "categories"):
        if key not in data:
            raise DatasetError(f"{json_path} has no '{key}' list: not a COCO detection file")
    root = Path(image_root) if image_root is not None else json_path.parent
    skipped: Counter = Counter()
    try:
        categories = {int(c["id"]): str(c["name"]) for c in data["categories"]}
        listed = {int(i["id"]): ImageRecord(int(i["id"]), str(i["file_name"]), int(i["width"]), int(i["height"]))
                  for i in data["images"]}
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{json_path}: an image or category entry lacks an integer id, file_name, width, height "
                           f"or name ({type(e).__name__}: {e}); COCO ids are whole numbers") from None
    images = check_image_files(listed, root, str(json_path), skipped, missing, allow_outside)
    dropped = set(listed) - set(images)
    raw = [a for a in data["annotations"] if a.get("image_id") not in dropped]
    anns = validate_annotations(images, raw, categories, str(json_path), skipped)
    return DetectionDataset(images, anns, categories, root, skipped, name or json_path.stem)
