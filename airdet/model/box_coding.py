"""Faster R-CNN's box bookkeeping, owned here instead of imported from torchvision's private ``_utils``:
box deltas (encode / decode), IoU matching with two thresholds, and balanced fg / bg sampling.

Semantics follow the standard Faster R-CNN conventions (and equal torchvision's on the same inputs, which a test
checks), so that checkpoints trained with either give the same numbers.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor


def clip_boxes(boxes: Tensor, sizes: Tensor) -> Tensor:
    """Clip XYXY boxes [..., 4] to their images: ``sizes`` [..., 2] (height, width), broadcast against the boxes'
    leading axes. The one box clip of the package (proposals, detections, every engine)."""
    sizes = sizes.to(boxes.dtype)
    upper = torch.stack([sizes[..., 1], sizes[..., 0], sizes[..., 1], sizes[..., 0]], dim=-1)
    return torch.minimum(boxes.clamp(min=0), upper)


class BoxCoder:
    """Boxes <-> (dx, dy, dw, dh) deltas relative to reference boxes, scaled by ``weights``.

    Args:
        weights: (wx, wy, ww, wh) multipliers of the four deltas, e.g. (10, 10, 5, 5) for the box head.
        clip: largest dw / dh accepted when decoding, so that exp() cannot overflow (log(1000 / 16)).
    """

    def __init__(self, weights: tuple[float, float, float, float], clip: float = math.log(1000.0 / 16)) -> None:
        self.weights = tuple(float(w) for w in weights)
        self.clip = clip

    @staticmethod
    def _centres(boxes: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        w = boxes[:, 2] - boxes[:, 0]
        h = boxes[:, 3] - boxes[:, 1]
        return boxes[:, 0] + 0.5 * w, boxes[:, 1] + 0.5 * h, w, h

    def encode_single(self, targets: Tensor, references: Tensor) -> Tensor:
        """targets [M, 4], references [M, 4] XYXY -> deltas [M, 4] that turn each reference into its target."""
        wx, wy, ww, wh = self.weights
        rx, ry, rw, rh = self._centres(references)
        tx, ty, tw, th = self._centres(targets)
        return torch.stack([wx * (tx - rx) / rw, wy * (ty - ry) / rh,
                            ww * torch.log(tw / rw), wh * torch.log(th / rh)], dim=1)

    def decode_single(self, deltas: Tensor, references: Tensor) -> Tensor:
        """deltas [M, 4], references [M, 4] XYXY -> boxes [M, 4] XYXY (dw, dh clipped at ``clip``)."""
        references = references.to(deltas.dtype)
        wx, wy, ww, wh = self.weights
        rx, ry, rw, rh = self._centres(references)
        dx, dy = deltas[:, 0] / wx, deltas[:, 1] / wy
        dw = torch.clamp(deltas[:, 2] / ww, max=self.clip)
        dh = torch.clamp(deltas[:, 3] / wh, max=self.clip)
        cx, cy = dx * rw + rx, dy * rh + ry
        half_w, half_h = 0.5 * (torch.exp(dw) * rw), 0.5 * (torch.exp(dh) * rh)
        return torch.stack([cx - half_w, cy - half_h, cx + half_w, cy + half_h], dim=1)


class Matcher:
    """Each prediction to its best ground-truth box by IoU, with two thresholds.

    Returns per prediction the index of its gt box, ``BELOW_LOW_THRESHOLD`` (-1, background) or
    ``BETWEEN_THRESHOLDS`` (-2, ignored).

    Args:
        high: IoU at or above which a prediction is foreground.
        low: IoU below which it is background.
        allow_low_quality_matches: also keep, for every gt box, the predictions that overlap it most even when under
            ``high`` (the RPN's rule, so that no gt box is left without an anchor).
    """

    BELOW_LOW_THRESHOLD = -1
    BETWEEN_THRESHOLDS = -2

    def __init__(self, high: float, low: float, allow_low_quality_matches: bool = False) -> None:
        if low > high:
            raise ValueError(f"Matcher: low threshold {low} above high threshold {high}")
        self.high, self.low = high, low
        self.allow_low_quality_matches = allow_low_quality_matches

    def __call__(self, quality: Tensor) -> Tensor:
        """quality [G, P] IoU of every gt box with every prediction (G >= 1) -> matches [P]."""
        if quality.numel() == 0:
            raise ValueError("Matcher: no ground-truth boxes or no predictions to match")
        best, matches = quality.max(dim=0)
        original = matches.clone() if self.allow_low_quality_matches else None
        matches[best < self.low] = self.BELOW_LOW_THRESHOLD
        matches[(best >= self.low) & (best < self.high)] = self.BETWEEN_THRESHOLDS
        if original is not None:
            best_per_gt = quality.max(dim=1).values
            # Predictions tied for a gt box's best overlap get their own best match back.
            rows = torch.nonzero(quality == best_per_gt[:, None])[:, 1]
            matches[rows] = original[rows]
        return matches


class BalancedSampler:
    """Per image, a random subset of ``batch_size_per_image`` entries, at most ``positive_fraction`` foreground.

    Entries are labelled 1 (foreground), 0 (background) or anything else (ignored). Draws use torch's global RNG:
    the positives' permutation first, then the negatives'.
    """

    def __init__(self, batch_size_per_image: int, positive_fraction: float) -> None:
        self.batch_size_per_image = batch_size_per_image
        self.positive_fraction = positive_fraction

    def __call__(self, labels: list[Tensor]) -> tuple[list[Tensor], list[Tensor]]:
        """labels: per image [M_i] -> (foreground masks, background masks), each per image [M_i] uint8."""
        positives, negatives = [], []
        for lab in labels:
            pos = torch.nonzero(lab >= 1).squeeze(1)
            neg = torch.nonzero(lab == 0).squeeze(1)
            n_pos = min(pos.numel(), int(self.batch_size_per_image * self.positive_fraction))
            n_neg = min(neg.numel(), self.batch_size_per_image - n_pos)
            pos = pos[torch.randperm(pos.numel(), device=pos.device)[:n_pos]]
            neg = neg[torch.randperm(neg.numel(), device=neg.device)[:n_neg]]
            pos_mask = torch.zeros_like(lab, dtype=torch.uint8)
            neg_mask = torch.zeros_like(lab, dtype=torch.uint8)
            pos_mask[pos] = 1
            neg_mask[neg] = 1
            positives.append(pos_mask)
            negatives.append(neg_mask)
        return positives, negatives
