"""Per-class score calibration as rules (``ClassRegistry.calibrate``): a logit shift per class, so that one
threshold means more nearly the same for every class. A calibrated score is ``sigmoid(logit(raw) - shift)``,
monotone within a class, so rankings and COCO AP never change. The functions take the engine as a ``run``
callable (images, prototypes, threshold -> per image (boxes, scores, labels)) and its support encoder."""
from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..defaults import CALIBRATION_FLOOR, CALIBRATION_OTHERS, SCORE_THRESHOLD
from ..images import ImageLike, load_image
from ..structures import ClassPrototypes, check_box
from .entries import BankEntry, DetectionSet
from .measures import box_iou, covered, logit, sigmoid

Run = Callable[[list, ClassPrototypes, float], list[tuple[np.ndarray, np.ndarray, np.ndarray]]]
Encode = Callable[[np.ndarray, np.ndarray], tuple[ClassPrototypes, Any]]


def background_frames(background: Sequence[ImageLike], rate: float,
                      ignore: Sequence[Sequence[Sequence[float]]] | None = None
                      ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Checked calibration frames: (each [H, W, 3] uint8, its [R, 4] XYXY regions that are no false alarm).

    Raises:
        ValueError: no frame, an undecodable one, a rate that is not > 0, or ``ignore`` not one box list per frame
            (or a box outside its frame).
    """
    frames = [load_image(im, what=f"background frame {i}") for i, im in enumerate(background)]
    if not frames:
        raise ValueError("background: give at least one frame (images holding none of the classes)")
    if not 0 < rate:
        raise ValueError(f"rate must be > 0 false alarms per frame, got {rate}")
    regions = [np.zeros((0, 4))] * len(frames)
    if ignore is not None:
        if isinstance(ignore, (str, bytes)) or len(ignore) != len(frames):
            raise ValueError(f"ignore: one list of boxes per background frame ({len(frames)}), got "
                             f"{len(ignore) if hasattr(ignore, '__len__') else type(ignore).__name__}")
        regions = [np.stack([check_box(b, f.shape[0], f.shape[1], f"ignore: frame {i}, box {j}")
                             for j, b in enumerate(boxes)]) if len(boxes) else np.zeros((0, 4))
                   for i, (f, boxes) in enumerate(zip(frames, ignore))]
    return frames, regions


def background_shifts(run: Run, dset: DetectionSet, frames: list[np.ndarray], regions: list[np.ndarray] | None,
                      rate: float, names: list[str]) -> dict[str, float | None]:
    """Each class's shift from frames of the place: every class runs on them together, as detection runs them (a
    class alone fires more there than beside the others that share its proposals), and each class's shift puts its
    ceil(``rate`` x frames)-th highest score there (detections covering half of a region of ``regions`` left out)
    at ``SCORE_THRESHOLD``; a class quiet on the background is not raised (shift 0)."""
    regions = regions or [np.zeros((0, 4))] * len(frames)
    scores: list[list[float]] = [[] for _ in dset.names]
    for f, ignored in zip(frames, regions):
        b, sc, lb = run([f], dset.prototypes, CALIBRATION_FLOOR)[0]
        alarm = ~covered(np.asarray(b, np.float64).reshape(-1, 4), ignored)
        for v, c in zip(sc[alarm].tolist(), lb[alarm].tolist()):
            scores[int(c)].append(v)
    k = max(1, int(np.ceil(rate * len(frames))))
    out: dict[str, float | None] = {}
    for name in names:
        mine = sorted(scores[dset.names.index(name)], reverse=True)
        if len(mine) < k:  # quiet on the background: not raised
            out[name] = 0.0
            continue
        shift = logit(np.asarray([mine[k - 1]]))[0] - logit(np.asarray([SCORE_THRESHOLD]))[0]
        out[name] = float(max(shift, 0.0))
    return out


def shots_shift(encode: Encode, run: Run, e: BankEntry, entries: list[BankEntry]) -> float | None:
    """A class's shift from its own shots, each left out in turn (positives: the best score of a box on the shot's
    crop at IoU >= 0.5 with its box), against its negatives' crops and the first shots of up to
    ``CALIBRATION_OTHERS`` other classes (the best score on them): the midpoint of the two means in logits becomes
    0.5. None (left uncalibrated) for a class with one shot, or nothing wrong to score against."""
    if e.supports is None or e.shots < 2:
        return None
    crops, boxes = e.supports.crops, np.asarray(e.supports.boxes, np.float32)
    positives = []
    for k in range(len(crops)):
        rest = [j for j in range(len(crops)) if j != k]
        proto, _ = encode(crops[rest], boxes[rest])
        b, sc, _ = run([crops[k]], proto, CALIBRATION_FLOOR)[0]
        hit = sc[box_iou(b, boxes[k: k + 1])[:, 0] >= 0.5] if len(b) else sc[:0]
        positives.append(float(hit.max()) if len(hit) else CALIBRATION_FLOOR)
    wrong = list(e.negatives.crops.crops) if e.negatives is not None else []
    wrong += [o.supports.crops[0] for o in entries if o.name != e.name and o.supports is not None
              ][:CALIBRATION_OTHERS]
    if not wrong:
        return None
    negatives = []
    for crop in wrong:
        _, sc, _ = run([crop], e.prototype, CALIBRATION_FLOOR)[0]
        negatives.append(float(sc.max()) if len(sc) else CALIBRATION_FLOOR)
    return float((logit(np.asarray(positives)).mean() + logit(np.asarray(negatives)).mean()) / 2)


def shots_below(run: Run, dset: DetectionSet, entries: list[BankEntry], names: list[str] | None,
                score_threshold: float = SCORE_THRESHOLD) -> dict[str, tuple[int, int]]:
    """Per class with stored crops (``names``: those only): (how many of its own shots its calibration takes under
    ``score_threshold``, how many it detects there uncalibrated). A shot is detected when the class scores a box at
    IoU >= 0.5 with the shot's box on the shot's crop, ``run`` running every class as detection does. A class whose
    calibration loses its own examples will lose them in the field: the rate was too low for it."""
    out: dict[str, tuple[int, int]] = {}
    for e in entries:
        if e.supports is None or (names is not None and e.name not in names):
            continue
        c, lost, raw = dset.names.index(e.name), 0, 0
        for crop, box in zip(e.supports.crops, np.asarray(e.supports.boxes, np.float32)):
            b, s, lb = run([crop], dset.prototypes, CALIBRATION_FLOOR)[0]
            mine = (lb == c) & (box_iou(b, box[None])[:, 0] >= 0.5) if len(b) else np.zeros(0, bool)
            best = float(s[mine].max()) if mine.any() else 0.0
            if best >= score_threshold:
                raw += 1
                lost += bool(sigmoid(logit(np.asarray([best])) - (e.calibration or 0.0))[0] < score_threshold)
        out[e.name] = (lost, raw)
    return out


def engine_threshold(dset: DetectionSet, score_threshold: float) -> float:
    """The raw threshold an engine runs at for calibrated scores: the lowest raw score that any class calibrates to
    ``score_threshold``."""
    if score_threshold <= 0:
        return score_threshold
    return float(sigmoid(logit(np.asarray([score_threshold])) + dset.calibration).min())


def calibrated(scores: np.ndarray, labels: np.ndarray, shifts: np.ndarray, score_threshold: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """Raw scores [D] of classes ``labels`` [D] -> (the order of the detections that keep a calibrated score of at
    least ``score_threshold``, by calibrated score; every calibrated score [D] float32)."""
    cal = sigmoid(logit(scores) - shifts[labels]).astype(np.float32)
    order = np.argsort(-cal, kind="stable")
    return order[cal[order] >= score_threshold], cal
