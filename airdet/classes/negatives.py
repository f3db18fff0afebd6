"""Negatives as rules (``ClassRegistry.add_negatives``): regions that look like a class but are not, each encoded as a
one-shot prototype and scored on the detections of the classes it guards, on each detection's own box, in the same
engine call (``AirDet.score_negatives``): a negative takes no proposal, no quota and no place among the detections,
and costs one relation-head row per detection it guards.

A detection goes when a negative that guards its class scores its box with a logit at least the class's own logit
there, less the negative's offset and ``NEGATIVE_LOGIT_MARGIN`` (``negative_inputs`` turns these into each
negative's slack, ``negatives_win`` compares). Scoring the negative on the detection's own box, rather than letting
it find its own boxes, is what makes "wrong" hold for small boxes: a negative run as a class of its own often had no
proposal on a 30-pixel region, and a box of its own would have to overlap the class's. A class's negative gets, as
its offset, how far it scores the marked region below the class there (``shortfalls``), made up in full (up to
``NEGATIVE_MAX_OFFSET``), so that the box marked wrong goes whatever the two score there; shared negatives have
none. A region that is one of the class's own shots is refused (``refuse_own_shots``):
marking the class's own example wrong would suppress the class itself.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..defaults import (CALIBRATION_FLOOR, NEGATIVE_IOU, NEGATIVE_LOGIT_MARGIN, NEGATIVE_MAX_OFFSET,
                        NEGATIVE_SAME_AS_SHOT, NEGATIVE_SAME_PIXELS)
from ..images import ImageLike, load_image
from ..structures import ClassPrototypes, NegativeInputs
from .entries import BankEntry, DetectionSet, as_array
from .measures import box_iou, logit

# the engine at one scale with negatives: (images, prototypes, threshold, size, negatives) -> per image (boxes,
# scores, labels, negative_logits, class_logits)
RunAt = Callable[[list, ClassPrototypes, float, Any, NegativeInputs], list[tuple[np.ndarray, ...]]]
Encode = Callable[[np.ndarray, np.ndarray], tuple[ClassPrototypes, Any]]


def negative_inputs(dset: DetectionSet, margin: float = NEGATIVE_LOGIT_MARGIN,
                    max_offset: float = NEGATIVE_MAX_OFFSET) -> NegativeInputs | None:
    """What the engine scores the detection set's negatives with (None: no negative): their ROI prototypes, the class
    each guards, and each one's slack, ``margin`` plus its offset (at most ``max_offset``, a last guard on offsets
    read from elsewhere)."""
    if dset.negatives is None or not len(dset.negatives):
        return None
    offsets = np.asarray(dset.offsets, np.float64) if len(dset.offsets) else np.zeros(len(dset.negatives))
    slack = (margin + np.minimum(offsets, max_offset)).astype(np.float32)
    return NegativeInputs(dset.negatives.roi, np.asarray(dset.guards, np.int64), slack)


def negatives_win(negative_logits: np.ndarray, class_logits: np.ndarray) -> np.ndarray:
    """[D] bool, the detections a guarding negative wins: its logit on the box plus its slack at least the class's
    own logit there. A tie goes (>=): near 1 both saturate, and a look-alike that ties the class there is one."""
    return np.asarray(negative_logits) >= np.asarray(class_logits)


def negative_offset(class_score: float, negative_score: float) -> float:
    """``negative_offset_logits`` from the scores (probabilities) the class and the negative give the region."""
    return negative_offset_logits(float(logit(np.asarray([class_score]))[0]),
                                  float(logit(np.asarray([negative_score]))[0]))


def negative_offset_logits(class_logit: float, negative_logit: float) -> float:
    """A class's negative's offset (logits, >= 0) from the logits the class and the negative give the box it was
    marked on: the negative's shortfall there, in full up to ``NEGATIVE_MAX_OFFSET``. A one-shot negative of the very
    region often scores it below a 3-shot class (0.42 against 0.65 on a 69-pixel book of the demo scenes); made up,
    the negative wins wherever its lead over the class is at least its lead on the marked box: there, and on boxes
    at least as like it."""
    return min(max(class_logit - negative_logit, 0.0), NEGATIVE_MAX_OFFSET)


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


def shortfalls(run_at: RunAt, dset: DetectionSet, name: str, images: Sequence[ImageLike], boxes: np.ndarray,
               what: str) -> np.ndarray:
    """The offsets (``negative_offset``) of class ``name``'s last ``len(images)`` negatives, each marked on its
    image at its box [K, 4]: on the class's best detection at IoU >= ``NEGATIVE_IOU`` with the box, at the model's
    scale, the class's and the negative's scores on that very box, as detection compares them; 0 where the class
    has no such detection. Each negative is measured alone, so its own score is read, not the best of several."""
    c = dset.names.index(name)
    mine = np.flatnonzero(dset.guards == c)[-len(images):]
    loaded: dict[Any, np.ndarray] = {}
    offsets = np.zeros(len(images))
    for k, (image, box) in enumerate(zip(images, boxes)):
        key = str(image) if isinstance(image, (str, Path)) else id(image)
        if key not in loaded:  # an operator often marks several boxes on one frame
            loaded[key] = load_image(image, what=f"{what} {k}")
        alone = NegativeInputs(dset.negatives.roi[mine[k]: mine[k] + 1], np.asarray([c], np.int64),
                               np.zeros(1, np.float32))
        b, sc, lb, neg, own = run_at([loaded[key]], dset.prototypes, CALIBRATION_FLOOR, None, alone)[0]
        hit = np.flatnonzero((lb == c) & (box_iou(b, box[None])[:, 0] >= NEGATIVE_IOU)) if len(b) else []
        if len(hit):
            best = hit[np.argmax(sc[hit])]
            offsets[k] = negative_offset_logits(float(own[best]), float(neg[best]))
    return offsets

