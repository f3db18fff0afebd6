"""LVIS v1 JSON (COCO layout plus synonyms and exhaustiveness lists) as a DetectionDataset."""
from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

from .dataset import DatasetError, DetectionDataset, ImageRecord, check_image_files, read_json, validate_annotations


def normalise_name(name: str) -> str:
    """"pan_(for_cooking)" -> "pan", "Christmas_tree" -> "christmas tree"."""
    return re.sub(r"\s*\(.*?\)\s*", "", name.replace("_", " ")).strip().lower()


def load_lvis(json_path: str | Path, image_root: str | Path | None = None, missing: str = "error"
              ) -> tuple[DetectionDataset, dict[int, list[str]]]:
    """Read an LVIS JSON. Image files are taken from ``file_name`` or, as in LVIS v1, the tail of ``coco_url``.

    Returns:
        (dataset, synonyms): synonyms maps each category id to its normalised names (name and synonyms), used to
        resolve the paper's class names.
    """
    json_path = Path(json_path)
    data = read_json(json_path, "LVIS annotation file")
    root = Path(image_root) if image_root is not None else json_path.parent
    categories = {int(c["id"]): str(c["name"]) for c in data["categories"]}
    synonyms = {int(c["id"]): sorted({normalise_name(c["name"]), *map(normalise_name, c.get("synonyms", []))})
                for c in data["categories"]}
    images = {}
    for i in data["images"]:
        file_name = i.get("file_name") or "/".join(str(i.get("coco_url", "")).split("/")[-2:])
        if not file_name:
            raise DatasetError(f"{json_path}: image {i.get('id')} has neither file_name nor coco_url")
        images[int(i["id"])] = ImageRecord(int(i["id"]), file_name, int(i["width"]), int(i["height"]))
    skipped: Counter = Counter()
    images = check_image_files(images, root, str(json_path), skipped, missing)
    raw = [a for a in data["annotations"] if a.get("image_id") in images]
    anns = validate_annotations(images, raw, categories, str(json_path), skipped)
    return DetectionDataset(images, anns, categories, root, skipped, json_path.stem), synonyms
