"""The query image's resizing, normalisation and padding in numpy, for the torch-free runtime.

``ImageTransform`` (``airdet.model.transform``) does this in PyTorch for every other engine; this restates its test
path (short side to ``min_size_test``, long side at most ``max_size``, bilinear with half-pixel centres and no
antialiasing, as ``F.interpolate(..., align_corners=False)``, zero padding to a multiple of ``size_divisible``)
so that the exported graphs get the same input. ``tests/runtime/test_preprocess.py`` holds the two to 1e-5.
"""
from __future__ import annotations

import math

import numpy as np


def resized_size(height: int, width: int, min_size: int, max_size: int) -> tuple[int, int]:
    """(h, w) after resizing: the short side to ``min_size`` unless the long side would pass ``max_size``."""
    s = min(min_size / min(height, width), max_size / max(height, width))
    return max(1, round(height * s)), max(1, round(width * s))


def _taps(out: int, inp: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Source indices and weights of a linear resize along one axis (half-pixel centres, clamped at the edges)."""
    src = np.maximum((np.arange(out, dtype=np.float64) + 0.5) * (inp / out) - 0.5, 0.0)
    i0 = np.minimum(src.astype(np.int64), inp - 1)
    i1 = np.minimum(i0 + 1, inp - 1)
    return i0, i1, (src - i0).astype(np.float32)


def resize_bilinear(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """[H, W, C] float32 -> [height, width, C] float32, bilinear, ``align_corners=False``, no antialiasing."""
    r0, r1, wr = _taps(height, image.shape[0])
    c0, c1, wc = _taps(width, image.shape[1])
    rows = image[r0] * (1 - wr)[:, None, None] + image[r1] * wr[:, None, None]
    return rows[:, c0] * (1 - wc)[None, :, None] + rows[:, c1] * wc[None, :, None]


def prepare_query(image: np.ndarray, settings: dict) -> tuple[np.ndarray, tuple[int, int], tuple[float, float]]:
    """One query image -> the query graph's input.

    Args:
        image: [H, W, 3] uint8 RGB.
        settings: the engine manifest's ``preprocess`` record (pixel_mean, pixel_std, channel_order,
            min_size_test, max_size, size_divisible).

    Returns:
        (batch [1, 3, Hp, Wp] float32 normalised and zero-padded, the resized (h, w) before padding, the
        (x, y) factors from input to resized pixels).
    """
    h, w = image.shape[:2]
    nh, nw = resized_size(h, w, settings["min_size_test"], settings["max_size"])
    x = resize_bilinear(image.astype(np.float32) / np.float32(255.0), nh, nw)
    if settings["channel_order"] == "bgr":
        x = x[..., ::-1]
    mean = np.asarray(settings["pixel_mean"], np.float32)
    std = np.asarray(settings["pixel_std"], np.float32)
    x = (x - mean) / std
    d = settings["size_divisible"]
    hp, wp = int(math.ceil(nh / d) * d), int(math.ceil(nw / d) * d)
    batch = np.zeros((1, 3, hp, wp), np.float32)
    batch[0, :, :nh, :nw] = x.transpose(2, 0, 1)
    return batch, (nh, nw), (nw / w, nh / h)


def prepare_supports(crops: np.ndarray) -> np.ndarray:
    """Support crops [K, S, S, 3] uint8 -> the support graph's input [K, 3, S, S] float32 in [0, 1] (the graph
    normalises them itself)."""
    return np.ascontiguousarray(crops.transpose(0, 3, 1, 2), dtype=np.float32) / np.float32(255.0)
