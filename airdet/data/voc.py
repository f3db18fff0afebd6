"""PASCAL VOC (XML per image) converted on load into a DetectionDataset with COCO semantics."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

from .dataset import DatasetError, DetectionDataset, ImageRecord, check_image_files, validate_annotations

VOC_CLASSES = ("aeroplane", "bicycle", "bird", "boat", "bottle", "bus", "car", "cat", "chair", "cow", "diningtable",
               "dog", "horse", "motorbike", "person", "pottedplant", "sheep", "sofa", "train", "tvmonitor")


def load_voc(root: str | Path, image_set: str = "val", keep_difficult: bool = False,
             missing: str = "error") -> DetectionDataset:
    """Read ``root/ImageSets/Main/{image_set}.txt``, ``root/Annotations/*.xml`` and ``root/JPEGImages``.

    VOC's 1-based pixel coordinates become COCO's 0-based [x, y, w, h] (x1 - 1, y1 - 1, x2 - x1 + 1, ...).
    Category ids are 1..20 in VOC's alphabetical order. Difficult objects are skipped (counted) unless
    ``keep_difficult``.
    """
    root = Path(root)
    split_file = root / "ImageSets" / "Main" / f"{image_set}.txt"
    if not split_file.is_file():
        raise FileNotFoundError(f"no VOC image set file at {split_file}")
    categories = {i + 1: n for i, n in enumerate(VOC_CLASSES)}
    cat_of = {n: i for i, n in categories.items()}
    images, raw, skipped = {}, [], Counter()
    for img_id, stem in enumerate(split_file.read_text().split(), start=1):
        xml_path = root / "Annotations" / f"{stem}.xml"
        try:
            tree = ET.parse(xml_path).getroot()
        except (ET.ParseError, FileNotFoundError) as e:
            raise DatasetError(f"cannot read VOC annotation {xml_path} ({e})") from e
        size = tree.find("size")
        if size is None:
            raise DatasetError(f"{xml_path} has no <size>")
        w, h = int(float(size.findtext("width"))), int(float(size.findtext("height")))
        images[img_id] = ImageRecord(img_id, f"JPEGImages/{tree.findtext('filename') or stem + '.jpg'}", w, h)
        for obj in tree.iter("object"):
            cls = (obj.findtext("name") or "").strip()
            if cls not in cat_of:
                raise DatasetError(f"{xml_path}: unknown VOC class {cls!r}")
            if obj.findtext("difficult", "0").strip() == "1" and not keep_difficult:
                skipped["difficult object"] += 1
                continue
            bb = obj.find("bndbox")
            x1, y1, x2, y2 = (float(bb.findtext(k)) for k in ("xmin", "ymin", "xmax", "ymax"))
            raw.append({"id": len(raw) + 1, "image_id": img_id, "category_id": cat_of[cls],
                        "bbox": [x1 - 1, y1 - 1, x2 - x1 + 1, y2 - y1 + 1]})
    images = check_image_files(images, root, str(root), skipped, missing)
    raw = [a for a in raw if a["image_id"] in images]
    anns = validate_annotations(images, raw, categories, str(root), skipped)
    return DetectionDataset(images, anns, categories, root, skipped, f"voc_{image_set}")
