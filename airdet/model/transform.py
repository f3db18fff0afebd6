"""Resizing, normalisation and batching of query images (short side / max size, padded to a stride multiple)."""
from __future__ import annotations

import math
import random

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def to_unit_float(images: Tensor, device: torch.device | str | None = None) -> Tensor:
    """uint8 images [..., 3, H, W] (0-255) -> float32 in [0, 1], on ``device``: the one conversion every input
    (queries, supports; API, training, evaluation) goes through before ``ImageTransform``."""
    return images.to(device, torch.float32) / 255.0


class ImageTransform(nn.Module):
    """Resize each query so its short side is ``min_size`` (long side at most ``max_size``), normalise, pad.

    Args:
        pixel_mean, pixel_std: statistics for inputs in [0, 1], in the backbone's channel order.
        min_size_train: short sides drawn at random in training (multi-scale augmentation).
        min_size_test, max_size: short side at test time, and the cap on the long side.
        size_divisible: padding multiple (32 keeps res2 exactly 4x res4).
        channel_order: "rgb", or "bgr" for backbones trained on BGR input (detectron2's MSRA ResNets): inputs stay
            RGB everywhere else and are flipped here, right before the normalisation.
        extra_test_sizes, extra_test_max_box, extra_test_min_box: further test scales and what they may contribute
            (``airdet.query_scales``); kept here so that an export records them, used by the detectors' merge.
    """

    def __init__(self, pixel_mean: tuple[float, ...], pixel_std: tuple[float, ...], min_size_train: tuple[int, ...],
                 min_size_test: int, max_size: int, size_divisible: int = 32, channel_order: str = "rgb",
                 extra_test_sizes: tuple[int, ...] = (), extra_test_max_box: float = 0.0,
                 extra_test_min_box: float = 0.0) -> None:
        super().__init__()
        if channel_order not in ("rgb", "bgr"):
            raise ValueError(f"channel_order must be 'rgb' or 'bgr', got {channel_order!r}")
        self.channel_order = channel_order
        self.register_buffer("mean", torch.tensor(pixel_mean).view(3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(pixel_std).view(3, 1, 1), persistent=False)
        self.min_size_train = tuple(min_size_train)
        self.min_size_test = min_size_test
        self.max_size = max_size
        self.size_divisible = size_divisible
        self.extra_test_sizes = tuple(int(v) for v in extra_test_sizes)
        self.extra_test_max_box = float(extra_test_max_box)
        self.extra_test_min_box = float(extra_test_min_box)

    def normalize(self, images: Tensor) -> Tensor:
        """[..., 3, H, W] RGB in [0, 1] -> normalised, in the backbone's channel order."""
        if self.channel_order == "bgr":
            images = images.flip(-3)
        return (images - self.mean) / self.std

    def scale_for(self, height: int, width: int, min_size: int) -> float:
        return min(min_size / min(height, width), self.max_size / max(height, width))

    def forward(self, images: list[Tensor], size: tuple[int, int] | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """images: list of [3, H_i, W_i] float RGB in [0, 1]; ``size``: (short side, long-side cap) at test time
        instead of (``min_size_test``, ``max_size``) (another query scale, ``airdet.query_scales``).

        Returns:
            batch [B, 3, H, W] normalised and zero-padded; image_sizes [B, 2] (h, w) after resizing, before padding;
            box_scales [B, 4], per-coordinate factors (resized / original) for XYXY boxes.
        """
        resized, sizes, scales = [], [], []
        for img in images:
            # Python's RNG, seeded by the trainer, picks the training scale; test time is deterministic.
            min_size = random.choice(self.min_size_train) if self.training else self.min_size_test
            h, w = img.shape[-2:]
            s = self.scale_for(h, w, min_size) if size is None or self.training else \
                min(size[0] / min(h, w), size[1] / max(h, w))
            nh, nw = max(1, round(h * s)), max(1, round(w * s))
            x = F.interpolate(img[None], size=(nh, nw), mode="bilinear", align_corners=False)[0]
            resized.append(self.normalize(x))
            sizes.append((nh, nw))
            scales.append((nw / w, nh / h, nw / w, nh / h))
        d = self.size_divisible
        hp = int(math.ceil(max(s[0] for s in sizes) / d) * d)
        wp = int(math.ceil(max(s[1] for s in sizes) / d) * d)
        batch = images[0].new_zeros(len(images), 3, hp, wp)
        for i, x in enumerate(resized):
            batch[i, :, : x.shape[1], : x.shape[2]] = x
        sizes_t = torch.tensor(sizes, device=batch.device)
        return batch, sizes_t, torch.tensor(scales, device=batch.device)
