"""Negatives as rules (``ClassRegistry.add_negatives``): regions that look like a class but are not, encoded as
one-shot prototypes and run as pseudo-classes beside the classes, in a run of their own. The functions take the
engine as a ``run`` callable (images, prototypes, threshold -> per image (boxes, scores, labels)), so every engine
shares them.

A detection goes when a negative that guards its class scores an overlapping box (IoU >= ``NEGATIVE_IOU``) with a
logit at least the class's, less the negative's offset and ``NEGATIVE_LOGIT_MARGIN`` (``suppress_by_negatives``).
A class's negative gets, as its offset, how far it scores the marked region below the class there, measured as
detection runs them when it is added (``shortfalls``) and made up as ``negative_offset`` rules (in full up to a
logit where the negative saturates on its region, 0.25 where it does not), so that the region marked wrong is
dropped where the two saturate near 1 (a one-shot negative of the very region a class scores 0.9966 scores 0.9927);
shared negatives have none. A region that is one of the class's own shots is refused (``refuse_own_shots``):
marking the class's own example wrong would suppress the class itself.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..defaults import (CALIBRATION_FLOOR, NEGATIVE_IOU, NEGATIVE_LOGIT_MARGIN, NEGATIVE_MAX_OFFSET,
                        NEGATIVE_MAX_SATURATED_OFFSET, NEGATIVE_SAME_AS_SHOT, NEGATIVE_SAME_PIXELS, NEGATIVE_SATURATED)
from ..images import ImageLike, load_image
from ..structures import ClassPrototypes
from .entries import BankEntry, DetectionSet, as_array
from .measures import box_iou, logit

Run = Callable[[list, ClassPrototypes, float], list[tuple[np.ndarray, np.ndarray, np.ndarray]]]
Encode = Callable[[np.ndarray, np.ndarray], tuple[ClassPrototypes, Any]]


def suppress_by_negatives(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, num_classes: int,
                          guards: np.ndarray, iou: float = NEGATIVE_IOU, margin: float = NEGATIVE_LOGIT_MARGIN,
                          offsets: np.ndarray | None = None, max_offset: float = NEGATIVE_MAX_SATURATED_OFFSET
                          ) -> np.ndarray:
    """Which detections survive the negatives: the engine ran the N classes and then M negatives as pseudo-classes
    (labels >= N); a class's detection goes when a negative that guards its class (``guards``: the class index, or
    -1 for every class) detected a box overlapping it at IoU >= ``iou`` whose logit is at least the detection's
    logit minus ``margin`` and the negative's offset (``offsets`` [M], zeros if None, each at most ``max_offset``):
    the relation head found the region at least as much like the negative as like the class, once the negative's
    shortfall on its own region is made up (``negative_offset`` sets how much at registration; ``max_offset`` is
    a last guard on offsets read from elsewhere). The negatives' own detections never survive.

    Returns:
        [D] bool, the detections to keep.
    """
    real = labels < num_classes
    if real.all():
        return real
    neg = np.flatnonzero(~real)
    keep = real.copy()
    r = np.flatnonzero(real)
    if len(r):
        which = labels[neg] - num_classes
        g = guards[which]
        slack = margin + (np.minimum(np.asarray(offsets, np.float64)[which], max_offset)
                          if offsets is not None and len(offsets) else 0.0)
        applies = (g[None, :] == -1) | (g[None, :] == labels[r][:, None])
        # a tie goes (>=): scores saturate at 1.0 in float32, and a look-alike that ties the class there is one
        close = logit(scores[neg])[None, :] + slack >= logit(scores[r])[:, None]
        beaten = applies & (box_iou(boxes[r], boxes[neg]) >= iou) & close
        keep[r[beaten.any(1)]] = False
    return keep


def negative_offset(class_score: float, negative_score: float) -> float:
    """A class's negative's offset (logits, >= 0) from the scores the class and the negative give the region it was
    marked on: the negative's shortfall there, made up to ``NEGATIVE_MAX_SATURATED_OFFSET`` where the negative
    scores its region at least ``NEGATIVE_SATURATED`` (near 1 a one-shot negative of the very region falls short of
    a 3-shot class by a logit that means nothing: 0.9927 against 0.9966 is 0.77), to ``NEGATIVE_MAX_OFFSET`` where
    it scores it lower (a poor match: a large offset would let it drop true detections anywhere)."""
    gap = float(max(logit(np.asarray([class_score]))[0] - logit(np.asarray([negative_score]))[0], 0.0))
    return min(gap, NEGATIVE_MAX_SATURATED_OFFSET if negative_score >= NEGATIVE_SATURATED else NEGATIVE_MAX_OFFSET)


def refuse_own_shots(what: str, crops: np.ndarray, kernels: list[np.ndarray], guarded: list[BankEntry],
                     encode: Encode) -> None:
    """Raise ValueError when a region (support crop [S, S, 3] and its res4 support kernel) is one of a guarded
    class's own shots: the same support crop within ``NEGATIVE_SAME_PIXELS`` mean levels, or a cosine of their res4
    support kernels >= ``NEGATIVE_SAME_AS_SHOT`` (marking the class's own example wrong would suppress the class)."""
    for e in guarded:
        if e.supports is None:
            continue
        shots = as_array(encode(e.supports.crops, e.supports.boxes)[1]).astype(np.float64)
        shots /= np.maximum(np.linalg.norm(shots, axis=1, keepdims=True), 1e-12)
        for i, k in enumerate(kernels):
            cos = shots @ (k / max(np.linalg.norm(k), 1e-12))
            # the same crop (a bank keeps its crops as JPEG, within a few levels), or the same to the network
            pixels = np.abs(e.supports.crops.astype(np.int16) - crops[i].astype(np.int16)).mean(axis=(1, 2, 3))
            same = np.flatnonzero((cos >= NEGATIVE_SAME_AS_SHOT) | (pixels < NEGATIVE_SAME_PIXELS))
            if len(same):
                raise ValueError(f"{what}: region {i} is class {e.name!r}'s own shot {int(same[0])} (cosine "
                                 f"{cos[same[0]]:.3f}, mean pixel difference {pixels[same[0]]:.1f}); a "
                                 "negative is a look-alike, not an example")


def shortfalls(run: Run, dset: DetectionSet, name: str, images: Sequence[ImageLike], boxes: np.ndarray, what: str
               ) -> np.ndarray:
    """The offsets (``negative_offset``) of class ``name``'s last ``len(images)`` negatives, each marked on its
    image at its box [K, 4]: the best box of the class in the classes' run and of the negative in the negatives'
    run at IoU >= ``NEGATIVE_IOU`` with the box, as detection runs them (the classes share their proposals, so
    the class scores the region otherwise alone); 0 where either finds no such box. Each distinct image (an
    operator often marks several boxes on one frame) is loaded and run once."""
    c = dset.names.index(name)
    mine = np.flatnonzero(dset.guards == c)[-len(images):]
    runs: dict[Any, tuple] = {}
    offsets = np.zeros(len(images))
    for k, (image, box) in enumerate(zip(images, boxes)):
        key = str(image) if isinstance(image, (str, Path)) else id(image)
        if key not in runs:
            im = load_image(image, what=f"{what} {k}")
            runs[key] = (run([im], dset.prototypes, CALIBRATION_FLOOR)[0],
                         run([im], dset.negatives, CALIBRATION_FLOOR)[0])
        best = []
        for (b, sc, lb), label in zip(runs[key], (c, mine[k])):
            hit = sc[(lb == label) & (box_iou(b, box[None])[:, 0] >= NEGATIVE_IOU)] if len(b) else sc[:0]
            best.append(float(hit.max()) if len(hit) else None)
        if best[0] is not None and best[1] is not None:
            offsets[k] = negative_offset(best[0], best[1])
    return offsets
