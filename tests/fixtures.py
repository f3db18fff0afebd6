"""Tiny COCO / VOC / LVIS-format data sets generated on the fly (never committed)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from airdet.demo import SHAPES, make_scene

CATEGORY_IDS = {"star": 1, "ring": 2, "cross": 3}


def make_coco(root: Path, n_images: int = 12, seed: int = 0, size=(120, 160),
              category_ids: dict[str, int] | None = None) -> Path:
    """Scenes with 1-3 of the demo shapes each; returns the JSON path (images in root/images)."""
    ids = category_ids or CATEGORY_IDS
    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True, exist_ok=True)
    images, anns = [], []
    for i in range(1, n_images + 1):
        shapes = [s for s in SHAPES if rng.random() < 0.6] or [SHAPES[i % 3]]
        img, objs = make_scene(rng, shapes, h=size[0], w=size[1])
        Image.fromarray(img).save(root / "images" / f"{i:04d}.jpg", quality=95)
        images.append({"id": i, "file_name": f"{i:04d}.jpg", "width": img.shape[1], "height": img.shape[0]})
        for shape, (x1, y1, x2, y2) in objs:
            anns.append({"id": len(anns) + 1, "image_id": i, "category_id": ids[shape],
                         "bbox": [x1, y1, x2 - x1, y2 - y1], "area": (x2 - x1) * (y2 - y1), "iscrowd": 0})
    path = root / "instances.json"
    path.write_text(json.dumps({"images": images, "annotations": anns,
                                "categories": [{"id": v, "name": k} for k, v in ids.items()]}))
    return path


def make_voc(root: Path) -> Path:
    """Two VOC images: one with a dog (1-based box 11..60 x 21..80) and a difficult cat, one with a person."""
    for d in ("Annotations", "JPEGImages", "ImageSets/Main"):
        (root / d).mkdir(parents=True, exist_ok=True)
    objects = {"a": [("dog", (11, 21, 60, 80), 0), ("cat", (5, 5, 30, 30), 1)], "b": [("person", (1, 1, 100, 90), 0)]}
    for stem, objs in objects.items():
        Image.fromarray(np.zeros((90, 100, 3), np.uint8)).save(root / "JPEGImages" / f"{stem}.jpg")
        xml = "".join(f"<object><name>{n}</name><difficult>{d}</difficult><bndbox><xmin>{b[0]}</xmin>"
                      f"<ymin>{b[1]}</ymin><xmax>{b[2]}</xmax><ymax>{b[3]}</ymax></bndbox></object>"
                      for n, b, d in objs)
        (root / "Annotations" / f"{stem}.xml").write_text(
            f"<annotation><filename>{stem}.jpg</filename><size><width>100</width><height>90</height>"
            f"<depth>3</depth></size>{xml}</annotation>")
    (root / "ImageSets/Main/val.txt").write_text("a\nb\n")
    return root
