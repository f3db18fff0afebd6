"""Scene composition: objects pasted on photo backgrounds under the paper's robot conditions (scale, illumination,
occlusion, blur), with boxes from the visible alpha.

Every random choice comes from the ``numpy.random.Generator`` passed in, so a (seed, index) pair fixes a scene.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .sources import ObjectAsset, load_asset, load_background

# A near object's long side, as a fraction of the frame's short side: from half the frame to larger than it.
NEAR_RANGE = (0.5, 1.3)


@dataclass
class PlacedObject:
    label: int  # class index, or -1 for an unannotated distractor
    box_xyxy: list[float]  # visible part
    visible: float  # visible fraction of the pasted object's pixels


def background_crop(rng: np.random.Generator, backgrounds: list[tuple[str, str]], h: int, w: int) -> np.ndarray:
    kind, name = backgrounds[int(rng.integers(len(backgrounds)))]
    bg = load_background(kind, name)
    scale = rng.uniform(max(h / bg.shape[0], w / bg.shape[1]), max(h / bg.shape[0], w / bg.shape[1]) * 2.0)
    bh, bw = max(h, int(bg.shape[0] * scale)), max(w, int(bg.shape[1] * scale))
    bg = cv2.resize(bg, (bw, bh), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    y, x = int(rng.integers(0, bh - h + 1)), int(rng.integers(0, bw - w + 1))
    crop = bg[y: y + h, x: x + w]
    return crop[:, ::-1].copy() if rng.random() < 0.5 else crop.copy()


def augment_object(rng: np.random.Generator, rgba: np.ndarray, long_side: float, photometric: bool = True
                   ) -> np.ndarray:
    """Scale to ``long_side``, flip, rotate (+-30 deg), perspective warp, colour/illumination jitter, blur."""
    h, w = rgba.shape[:2]
    s = long_side / max(h, w)
    nh, nw = max(2, round(h * s)), max(2, round(w * s))
    obj = cv2.resize(rgba, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    if rng.random() < 0.5:
        obj = obj[:, ::-1]
    # Rotation and perspective in one homography, on a canvas large enough to hold the result.
    pad = int(0.3 * max(nh, nw)) + 2
    obj = cv2.copyMakeBorder(np.ascontiguousarray(obj), pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    H, W = obj.shape[:2]
    angle = rng.uniform(-30, 30) if rng.random() < 0.5 else 0.0
    rot = np.vstack([cv2.getRotationMatrix2D((W / 2, H / 2), angle, 1.0), [0, 0, 1]])
    j = 0.08 * min(nh, nw) if rng.random() < 0.5 else 0.0
    src = np.float32([[pad, pad], [W - pad, pad], [W - pad, H - pad], [pad, H - pad]])
    dst = src + rng.uniform(-j, j, (4, 2)).astype(np.float32)
    M = cv2.getPerspectiveTransform(src, dst) @ rot
    obj = cv2.warpPerspective(obj, M, (W, H), flags=cv2.INTER_LINEAR, borderValue=0)
    if photometric:
        rgb = obj[..., :3].astype(np.float32)
        gain = rng.uniform(0.6, 1.4) * rng.uniform(0.85, 1.15, 3)  # illumination and colour cast
        rgb = (rgb - 128) * rng.uniform(0.7, 1.3) + 128 * gain
        obj = np.dstack([np.clip(rgb, 0, 255).astype(np.uint8), obj[..., 3]])
        if rng.random() < 0.3:
            k = int(rng.choice([3, 5]))
            obj = cv2.GaussianBlur(obj, (k, k), 0)
    ys, xs = np.nonzero(obj[..., 3] > 32)
    if len(ys) == 0:
        return obj[:1, :1]
    return obj[ys.min(): ys.max() + 1, xs.min(): xs.max() + 1]


def log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def compose(rng: np.random.Generator, objects: list[tuple[ObjectAsset, int]], backgrounds: list[tuple[str, str]],
            h: int = 480, w: int = 640, size_range: tuple[float, float] = (12, 0.7), occluder_prob: float = 0.3,
            min_visible: float = 0.3, near_prob: float = 0.0, near_range: tuple[float, float] = NEAR_RANGE,
            cut: bool = True) -> tuple[np.ndarray, list[PlacedObject]]:
    """Paste ``objects`` ((asset, label) pairs, in order: later ones occlude earlier ones) on a background crop.

    Object long sides are log-uniform between ``size_range[0]`` pixels (under COCO's 32x32 "small") and
    ``size_range[1]`` x the image's short side. With ``near_prob`` > 0 each object is, with that probability, near
    the camera instead: its long side log-uniform in ``near_range`` x the short side (up to larger than the frame),
    its centre anywhere in the frame, so that it fills the frame and, with ``cut``, is cut by its edges (without,
    it is shrunk to fit, as a far object too large is). A background patch may cover part of an object. Returns
    the scene and, per object, the box of its visible pixels (the part inside the frame: COCO's convention) and its
    visible fraction, the parts outside the frame counted as hidden (crowd-like if under ``min_visible``: the
    builder marks such boxes iscrowd so evaluation ignores them). With ``near_prob`` 0 no draw is added: the scenes
    of a seed are those of the builds before near objects.
    """
    img = background_crop(rng, backgrounds, h, w).astype(np.float32)
    owner = np.full((h, w), -1, np.int32)
    areas = []
    for i, (asset, _) in enumerate(objects):
        rgba = load_asset(asset)
        near = near_prob > 0 and rng.random() < near_prob
        lo, hi = (near_range[0] * min(h, w), near_range[1] * min(h, w)) if near else \
            (size_range[0], size_range[1] * min(h, w))
        obj = augment_object(rng, rgba, log_uniform(rng, lo, hi))
        oh, ow = obj.shape[:2]
        if near and cut:  # its centre anywhere in the frame: the rest may lie outside it
            y, x = int(rng.integers(-(oh // 2), h - oh // 2)), int(rng.integers(-(ow // 2), w - ow // 2))
        else:
            if oh >= h or ow >= w:
                s = 0.9 * min(h / oh, w / ow)
                obj = cv2.resize(obj, (max(2, int(ow * s)), max(2, int(oh * s))))
                oh, ow = obj.shape[:2]
            y, x = int(rng.integers(0, h - oh + 1)), int(rng.integers(0, w - ow + 1))
        areas.append(int((obj[..., 3] > 127).sum()))  # the whole object's, inside the frame or not
        # the part inside the frame: (vy, vx) its top left in the frame, vh x vw its size
        vy, vx = max(y, 0), max(x, 0)
        vh, vw = min(y + oh, h) - vy, min(x + ow, w) - vx
        if vh <= 0 or vw <= 0:
            continue
        part = obj[vy - y: vy - y + vh, vx - x: vx - x + vw]
        a = part[..., 3:4].astype(np.float32) / 255
        region = img[vy: vy + vh, vx: vx + vw]
        img[vy: vy + vh, vx: vx + vw] = region * (1 - a) + part[..., :3] * a
        owner[vy: vy + vh, vx: vx + vw][part[..., 3] > 127] = i
        if rng.random() < occluder_prob:  # a background patch over part of the object
            ph, pw = int(vh * rng.uniform(0.2, 0.5)), int(vw * rng.uniform(0.2, 0.5))
            if ph > 1 and pw > 1:
                py, px = vy + int(rng.integers(0, vh - ph + 1)), vx + int(rng.integers(0, vw - pw + 1))
                patch = background_crop(rng, backgrounds, ph, pw)
                img[py: py + ph, px: px + pw] = patch
                owner[py: py + ph, px: px + pw] = -1
    # Scene-level conditions: an illumination gradient, sensor noise, sometimes motion/defocus blur.
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    g = 1 + rng.uniform(-0.35, 0.35) * ((xx / w - 0.5) * rng.uniform(-1, 1) + (yy / h - 0.5) * rng.uniform(-1, 1))
    img = img * g[..., None] + rng.normal(0, rng.uniform(0, 8), (h, w, 1))
    if rng.random() < 0.2:
        k = int(rng.choice([3, 5, 7]))
        kernel = np.zeros((k, k), np.float32)
        kernel[k // 2] = 1.0 / k  # horizontal motion blur
        img = cv2.filter2D(img, -1, kernel if rng.random() < 0.5 else cv2.getGaussianKernel(k, 0) @
                           cv2.getGaussianKernel(k, 0).T)
    scene = np.clip(img, 0, 255).astype(np.uint8)
    placed = []
    for i, (_, label) in enumerate(objects):
        ys, xs = np.nonzero(owner == i)
        if len(ys) == 0:
            placed.append(PlacedObject(label, [0, 0, 0, 0], 0.0))
            continue
        placed.append(PlacedObject(label, [float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)],
                                   len(ys) / max(areas[i], 1)))
    return scene, placed
