"""Drawing detections on images."""
from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from .structures import Detections

PALETTE = [(230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
           (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212)]


def draw_detections(image: np.ndarray, dets: Detections, width: int = 2, score_threshold: float = 0.0,
                    track_ids: np.ndarray | None = None) -> Image.Image:
    """[H, W, 3] uint8 RGB image + detections -> PIL image with one coloured box and caption per detection
    scoring at least ``score_threshold`` (``track_ids``, [D], adds ``#id`` to the captions)."""
    img = Image.fromarray(image).convert("RGB")
    draw = ImageDraw.Draw(img)
    for i, (box, score, label) in enumerate(zip(dets.boxes_xyxy, dets.scores, dets.labels)):
        if float(score) < score_threshold:
            continue
        color = PALETTE[int(label) % len(PALETTE)]
        x1, y1, x2, y2 = (float(v) for v in box)
        draw.rectangle([x1, y1, x2, y2], outline=color, width=width)
        text = f"{dets.class_names[int(label)]} {score:.2f}"
        if track_ids is not None:
            text += f" #{int(track_ids[i])}"
        tw = draw.textlength(text)
        draw.rectangle([x1, max(0, y1 - 12), x1 + tw + 4, max(12, y1)], fill=color)
        draw.text((x1 + 2, max(0, y1 - 12)), text, fill=(0, 0, 0))
    return img
