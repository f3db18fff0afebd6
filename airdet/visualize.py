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
    scoring at least ``score_threshold`` (``track_ids``, [D], adds ``#id`` to the captions).

    Captions stay inside the image and, where there is room, off each other: each goes above its box, else just
    inside its top edge, else below it, at the first of these places no earlier caption covers (by score order);
    all boxes are drawn before any caption, so no box line crosses a caption's text."""
    img = Image.fromarray(image).convert("RGB")
    draw = ImageDraw.Draw(img)
    w, h = img.size
    shown = [i for i in range(len(dets.scores)) if float(dets.scores[i]) >= score_threshold]
    for i in shown:
        x1, y1, x2, y2 = (float(v) for v in dets.boxes_xyxy[i])
        draw.rectangle([x1, y1, x2, y2], outline=PALETTE[int(dets.labels[i]) % len(PALETTE)], width=width)
    placed: list[tuple[float, float, float, float]] = []
    for i in sorted(shown, key=lambda i: -float(dets.scores[i])):
        color = PALETTE[int(dets.labels[i]) % len(PALETTE)]
        x1, y1, x2, y2 = (float(v) for v in dets.boxes_xyxy[i])
        text = f"{dets.class_names[int(dets.labels[i])]} {float(dets.scores[i]):.2f}"
        if track_ids is not None:
            text += f" #{int(track_ids[i])}"
        left, top, right, bottom = draw.textbbox((0, 0), text)
        tw, th = right - left + 4, bottom - top + 4
        x = min(max(0.0, x1), max(0.0, w - tw))
        spots = [(x, y1 - th), (x, y1), (x, y2)]
        spots = [(sx, min(max(0.0, sy), max(0.0, h - th))) for sx, sy in spots]
        free = [sp for sp in spots if not any(sp[0] < r[2] and sp[0] + tw > r[0] and sp[1] < r[3] and sp[1] + th > r[1]
                                             for r in placed)]
        sx, sy = (free or spots)[0]
        placed.append((sx, sy, sx + tw, sy + th))
        draw.rectangle([sx, sy, sx + tw, sy + th], fill=color)
        draw.text((sx + 2 - left, sy + 2 - top), text, fill=(0, 0, 0))
    return img
