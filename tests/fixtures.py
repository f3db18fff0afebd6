"""Tiny COCO / VOC / LVIS-format data sets generated on the fly (never committed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from airdet.bench.shapes import CATEGORY_IDS, SHAPES, make_coco, make_scene  # noqa: F401 (re-exported)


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
