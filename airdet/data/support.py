"""Support crops by the paper's procedure: context margin, square zero-padding, resize, box rescaled into the crop."""
from __future__ import annotations

import math

import numpy as np
from PIL import Image


def crop_support(image: np.ndarray, box_xyxy: np.ndarray | list[float], size: int = 320,
                 context: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Cut a square support crop centred on the box.

    The square's side is the box's long side plus ``context`` pixels on each end; parts of the square outside the
    image are zero (the release clips to the image and zero-pads to a square, which is the same). It is resized to
    ``size`` x ``size`` with bilinear interpolation.

    Args:
        image: [H, W, 3] uint8 RGB.
        box_xyxy: the object box, XYXY in image pixels.
        size: side of the output crop.
        context: margin in pixels around the box's long side.

    Returns:
        (crop [size, size, 3] uint8, box [4] float32 XYXY in crop pixels).
    """
    x1, y1, x2, y2 = (float(v) for v in box_xyxy)
    side = int(math.ceil(max(x2 - x1, y2 - y1) + 2 * context))
    ox = int(math.floor((x1 + x2) / 2 - side / 2))
    oy = int(math.floor((y1 + y2) / 2 - side / 2))
    h, w = image.shape[:2]
    canvas = np.zeros((side, side, 3), dtype=np.uint8)
    sx0, sy0, sx1, sy1 = max(ox, 0), max(oy, 0), min(ox + side, w), min(oy + side, h)
    canvas[sy0 - oy: sy1 - oy, sx0 - ox: sx1 - ox] = image[sy0:sy1, sx0:sx1]
    crop = np.array(Image.fromarray(canvas).resize((size, size), Image.BILINEAR))
    scale = size / side
    box = np.array([(x1 - ox) * scale, (y1 - oy) * scale, (x2 - ox) * scale, (y2 - oy) * scale], dtype=np.float32)
    return crop, box
