"""Procedurally drawn shape scenes: a tiny COCO-format data set whose boxes are known exactly.

For smoke tests and timing benchmarks only (no accuracy claim rests on it): three shapes ("star", "ring",
"cross") on blurred gradient backgrounds, written as JPEGs under ``root/images`` with ``root/instances.json``.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFilter

SHAPES = ("star", "ring", "cross")


def _background(rng: np.random.Generator, h: int, w: int) -> Image.Image:
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
    c0, c1 = rng.uniform(40, 215, 3), rng.uniform(40, 215, 3)
    t = (xx * rng.uniform(-1, 1) + yy * rng.uniform(-1, 1))[..., None]
    t = (t - t.min()) / max(np.ptp(t), 1e-6)
    img = c0 * (1 - t) + c1 * t + rng.normal(0, 12, (h, w, 1))
    return Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)).filter(ImageFilter.GaussianBlur(1))


def _draw_shape(draw: ImageDraw.ImageDraw, shape: str, box: tuple[float, float, float, float]) -> None:
    x1, y1, x2, y2 = box
    cx, cy, r = (x1 + x2) / 2, (y1 + y2) / 2, (x2 - x1) / 2
    if shape == "star":
        pts = [(cx + (r if i % 2 == 0 else r * 0.45) * np.sin(i * np.pi / 5),
                cy - (r if i % 2 == 0 else r * 0.45) * np.cos(i * np.pi / 5)) for i in range(10)]
        draw.polygon(pts, fill=(250, 210, 20), outline=(120, 90, 0))
    elif shape == "ring":
        draw.ellipse(box, outline=(20, 60, 220), width=max(3, int(r * 0.35)))
    else:
        t = r * 0.35
        draw.rectangle([cx - t, y1, cx + t, y2], fill=(220, 30, 40))
        draw.rectangle([x1, cy - t, x2, cy + t], fill=(220, 30, 40))


def make_scene(rng: np.random.Generator, shapes: list[str], h: int = 480, w: int = 640
               ) -> tuple[np.ndarray, list[tuple[str, list[float]]]]:
    """A background with each shape drawn once at a random place and size; returns (image, [(shape, box)])."""
    img = _background(rng, h, w)
    draw = ImageDraw.Draw(img)
    placed: list[list[float]] = []
    objects = []
    for shape in shapes:
        for _ in range(50):
            s = float(rng.uniform(min(50, 0.3 * min(h, w)), min(140, 0.9 * min(h, w))))
            x1, y1 = float(rng.uniform(0, w - s)), float(rng.uniform(0, h - s))
            box = [x1, y1, x1 + s, y1 + s]
            if all(box[2] < p[0] or box[0] > p[2] or box[3] < p[1] or box[1] > p[3] for p in placed):
                break
        placed.append(box)
        _draw_shape(draw, shape, tuple(box))
        objects.append((shape, box))
    return np.asarray(img), objects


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
