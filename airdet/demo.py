"""`airdet demo`: the whole pipeline (register classes from 3 shots, detect, draw) on procedurally drawn scenes.

Until a trained model ships, the preset's detection heads are untrained and the demo says so: it shows that the
pipeline runs end to end and how fast, not what a trained model finds.
"""
from __future__ import annotations

import time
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


def run_demo(preset: str = "airdet_lite0", out_dir: str | Path = "outputs/demo", shots: int = 3,
             queries: int = 3, seed: int = 0, device: str = "cpu") -> dict:
    """Register the demo shapes from ``shots`` scenes each, detect them in ``queries`` scenes, draw the results."""
    from .api import Detector
    from .visualize import draw_detections

    rng = np.random.default_rng(seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    print(f"[airdet demo] building preset {preset!r} ...")
    det = Detector.from_preset(preset, device=device)
    print("[airdet demo] NOTE: no trained model ships yet, so the detection heads are UNTRAINED (random init):\n"
          "              the boxes below show the pipeline running, not what a trained AirDet finds.")
    t0 = time.perf_counter()
    for shape in SHAPES:
        images, boxes = [], []
        for _ in range(shots):
            img, objs = make_scene(rng, [shape])
            images.append(img)
            boxes.append(objs[0][1])
        det.add_class(shape, images, boxes)
    t_add = (time.perf_counter() - t0) / len(SHAPES)
    print(f"[airdet demo] registered {det.classes} from {shots} shots each ({t_add * 1000:.0f} ms per class)")
    times = []
    for q in range(queries):
        img, objs = make_scene(rng, list(SHAPES))
        t0 = time.perf_counter()
        dets = det.detect(img, score_threshold=0.3)
        times.append(time.perf_counter() - t0)
        path = out / f"query_{q}.jpg"
        draw_detections(img, dets).save(path, quality=90)
        print(f"[airdet demo] query {q}: {len(dets)} detections in {times[-1] * 1000:.0f} ms -> {path}")
    mean_ms = 1000 * float(np.mean(times[1:] if len(times) > 1 else times))
    print(f"[airdet demo] {mean_ms:.0f} ms per 640x480 image for {len(SHAPES)} classes (after warm-up)")
    return {"classes": det.classes, "ms_per_image": mean_ms, "ms_per_add_class": t_add * 1000}
