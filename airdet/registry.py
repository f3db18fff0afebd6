"""The class-bank half of a detector, the same whatever runs the network: validating shots, registering classes,
appending shots, and reading and writing bank files.

``Detector`` (PyTorch engines, ``airdet.api``) and ``OnnxDetector`` (the torch-free ONNX runtime,
``airdet.runtime.onnx_detector``) both derive from ``ClassRegistry`` and differ only in how they encode support
crops (``_encode``) and detect. Nothing here imports torch.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .class_bank import BankEntry, ClassBank, DetectionSet, Negatives, SupportCrops, as_array, shots_to_keep
from .defaults import (CALIBRATION_BACKGROUND_RATE, MAX_NEGATIVES, MAX_SHOTS, NEGATIVE_IOU, NEGATIVE_LOGIT_MARGIN,
                       NEGATIVE_MAX_OFFSET, NEGATIVE_MAX_SATURATED_OFFSET, NEGATIVE_SAME_AS_SHOT, NEGATIVE_SAME_PIXELS,
                       NEGATIVE_SATURATED, PROFILES, SCORE_THRESHOLD)
from .images import ImageLike, crop_support, load_image
from .query_scales import QueryScales, merge_scales
from .structures import ClassPrototypes, Detections, check_box


def support_shots(name: str, images: Sequence[ImageLike] | ImageLike, boxes: Sequence[Sequence[float]], size: int,
                  context: int) -> tuple[np.ndarray, np.ndarray]:
    """Validated shots of class ``name`` -> their support crops [K, S, S, 3] uint8 and boxes in crop pixels [K, 4]
    float32. A single image with a single box is accepted too.

    Raises:
        ValueError: an empty or mismatched support list, a box outside its image or of zero area, an undecodable
            image, naming the class and the shot.
    """
    images, boxes = _one_or_many(images, boxes)
    for what, value in (("images", images), ("boxes", boxes)):
        if value is None or isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
            raise ValueError(f"class {name!r}: {what} must be a list (one per support), got {type(value).__name__}")
    images, boxes = list(images), list(boxes)
    if not images:
        raise ValueError(f"class {name!r}: the support list is empty; give at least one image and box")
    if len(images) != len(boxes):
        raise ValueError(f"class {name!r}: {len(images)} images but {len(boxes)} boxes (one box per image)")
    crops, crop_boxes = [], []
    for i, (img, box) in enumerate(zip(images, boxes)):
        arr = load_image(img, what=f"class {name!r} support {i}")
        crop, b = crop_support(arr, check_box(box, arr.shape[0], arr.shape[1], f"class {name!r} support {i}"),
                               size, context)
        crops.append(crop)
        crop_boxes.append(b)
    return np.stack(crops), np.stack(crop_boxes).astype(np.float32)


def _one_or_many(images: Any, boxes: Any) -> tuple[Any, Any]:
    """A single image with a single box -> one-element lists; anything else as it is."""
    if isinstance(images, (str, Path, np.ndarray)) or hasattr(images, "convert"):
        images = [images]
        if len(boxes) == 4 and all(isinstance(v, (int, float, np.number)) for v in boxes):
            boxes = [boxes]
    return images, boxes


def _box_area(x: np.ndarray) -> np.ndarray:
    return np.clip(x[:, 2] - x[:, 0], 0, None) * np.clip(x[:, 3] - x[:, 1], 0, None)


def _intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection areas of XYXY boxes [A, 4] x [B, 4] -> [A, B]."""
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    return np.clip(rb - lt, 0, None).prod(-1)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of XYXY boxes [A, 4] x [B, 4] -> [A, B]."""
    inter = _intersection(a, b)
    return inter / np.maximum(_box_area(a)[:, None] + _box_area(b)[None, :] - inter, 1e-9)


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
        close = _logit(scores[neg])[None, :] + slack >= _logit(scores[r])[:, None]
        beaten = applies & (box_iou(boxes[r], boxes[neg]) >= iou) & close
        keep[r[beaten.any(1)]] = False
    return keep


CALIBRATION_FLOOR = 0.01  # the score given to "no box": the engine runs down to it when calibrating
CALIBRATION_OTHERS = 6  # other classes' first shots scored as wrong examples of a class


def negative_offset(class_score: float, negative_score: float) -> float:
    """A class's negative's offset (logits, >= 0) from the scores the class and the negative give the region it was
    marked on: the negative's shortfall there, made up to ``NEGATIVE_MAX_SATURATED_OFFSET`` where the negative
    scores its region at least ``NEGATIVE_SATURATED`` (near 1 a one-shot negative of the very region falls short of
    a 3-shot class by a logit that means nothing: 0.9927 against 0.9966 is 0.77), to ``NEGATIVE_MAX_OFFSET`` where
    it scores it lower (a poor match: a large offset would let it drop true detections anywhere)."""
    gap = float(max(_logit(np.asarray([class_score]))[0] - _logit(np.asarray([negative_score]))[0], 0.0))
    return min(gap, NEGATIVE_MAX_SATURATED_OFFSET if negative_score >= NEGATIVE_SATURATED else NEGATIVE_MAX_OFFSET)


def covered(boxes: np.ndarray, regions: np.ndarray, share: float = 0.5) -> np.ndarray:
    """Which XYXY ``boxes`` [D, 4] overlap one of ``regions`` [R, 4] by at least ``share`` of the smaller of the
    two (a part of an object, the object itself, or a box around it) -> [D] bool."""
    if not len(boxes) or not len(regions):
        return np.zeros(len(boxes), dtype=bool)
    smaller = np.minimum(_box_area(boxes)[:, None], _box_area(regions)[None, :])
    return (_intersection(boxes, regions) >= share * np.maximum(smaller, 1e-9)).any(1)


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, np.float64), 1e-4, 1 - 1e-4)
    return np.log(p / (1 - p))


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


class ClassRegistry:
    """Registered classes of one model, in registration order (= the label order of detections).

    A subclass sets ``fingerprint``, ``model_name``, ``support_size`` and ``support_context`` and implements
    ``_encode`` and ``prototype_layout``; ``_bank_device`` is where loaded prototypes go (None: numpy arrays).
    """

    fingerprint: str
    model_name: str
    support_size: int
    support_context: int
    _bank_device: Any = None
    # Report per-class calibrated scores (``calibrate``): off by default; the model's own scores stay in
    # ``Detections.raw_scores`` when on. Turning it on calibrates every class that has no calibration yet.
    calibrated_scores: bool = False
    # frames of the place holding none of the classes, kept by calibrate(background=...) for classes changed later,
    # with each frame's regions that are no false alarm (calibrate(ignore=...): [R, 4] XYXY, R may be 0)
    calibration_background: list[np.ndarray] | None = None
    calibration_ignore: list[np.ndarray] | None = None
    calibration_rate: float = CALIBRATION_BACKGROUND_RATE
    # the model's test scale and any extra query scales (``airdet.query_scales``), set by the subclass; None or no
    # extra sizes: one run at the model's own scale
    query_scales: QueryScales | None = None

    def __init__(self) -> None:
        self._bank = ClassBank()

    def _encode(self, crops: np.ndarray, boxes: np.ndarray) -> tuple[ClassPrototypes, np.ndarray]:
        """Support crops [K, S, S, 3] uint8 and boxes [K, 4] (crop pixels) -> (the class's prototype, each shot's
        res4 RPN kernel [K, C4], which ``add_shots``' rule compares)."""
        raise NotImplementedError

    def prototype_layout(self) -> dict[str, tuple[int, ...]]:
        """Bank tensor name -> the shape of one class's row: what bank files are checked against."""
        raise NotImplementedError

    def _run_at(self, images: list[np.ndarray], prototypes: ClassPrototypes, score_threshold: float,
                size: tuple[int, int] | None) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The engine on [H, W, 3] uint8 images (or what the subclass takes) and the given prototypes, the query
        resized to ``size`` (short side, long-side cap; None: the model's own): per image (boxes [D, 4] in its
        pixels, scores [D], labels [D] indexing the prototypes), by score; no negatives, no calibration."""
        raise NotImplementedError

    def _run(self, images: list[np.ndarray], prototypes: ClassPrototypes, score_threshold: float
             ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """``_run_at`` at the model's scale and, with ``query_scales``' extra sizes, at each of them, merged per
        class (``airdet.query_scales.merge_scales``)."""
        base = self._run_at(images, prototypes, score_threshold, None)
        qs = self.query_scales
        if qs is None or not qs.extra:
            return base
        extra = [self._run_at(images, prototypes, score_threshold, size) for size in qs.sizes()]
        out = []
        for i, im in enumerate(images):
            h, w = (im.shape[:2] if isinstance(im, np.ndarray) else tuple(im.shape[-2:]))
            out.append(merge_scales([base[i]] + [e[i] for e in extra], qs, int(h), int(w)))
        return out

    def set_query_scales(self, extra_sizes: Sequence[int] = (), max_box: float = 0.0) -> None:
        """Detect at the model's test scale and at each short side of ``extra_sizes`` too, merged per class; an
        extra scale keeps only the detections under ``max_box`` px (sqrt(w * h) at the model's own scale; 0: all).
        ``set_query_scales()`` goes back to one scale. The same as ``model.input.extra_test_sizes`` and
        ``extra_test_max_box`` in the config; classes, negatives and calibration all run at these scales."""
        if self.query_scales is None:
            raise RuntimeError("this detector has no test scale to add to")
        self.query_scales = dataclasses.replace(self.query_scales, extra=tuple(int(s) for s in extra_sizes),
                                                max_box=float(max_box))

    def set_profile(self, name: str) -> None:
        """A named query-scale setting (``airdet.defaults.PROFILES``): "fast" (one pass at the model's scale) or
        "accurate" (a second pass at a 720 px short side, merged). ValueError for another name."""
        if name not in PROFILES:
            raise ValueError(f"unknown profile {name!r}; choose from {sorted(PROFILES)}")
        self.set_query_scales(*PROFILES[name])

    @property
    def classes(self) -> list[str]:
        """Registered class names, in registration order (= the label order of detections)."""
        return self._bank.names

    def add_class(self, name: str, images: Sequence[ImageLike] | ImageLike,
                  boxes: Sequence[Sequence[float]], replace: bool = False) -> None:
        """Register a class from K shots: one box per support image. Encodes the supports once; no training.

        Args:
            name: class name (non-empty string).
            images: K support images (paths, PIL images or HWC arrays; gray, RGBA and 16-bit are converted).
                A single image with a single box is accepted too.
            boxes: K boxes, XYXY in pixels of their images (one per image).
            replace: replace a class of the same name instead of raising.

        Raises:
            ValueError: an empty or mismatched support list, a box outside its image or of zero area, an
                undecodable image, a duplicate name without ``replace``. The class bank is then unchanged.
        """
        self._bank.check_new(name, replace)
        crops, crop_boxes = support_shots(name, images, boxes, self.support_size, self.support_context)
        prototype, _ = self._encode(crops, crop_boxes)
        self._bank.add(name, prototype, shots=len(crops), replace=replace, supports=SupportCrops(crops, crop_boxes))
        self._recalibrate(name)

    def _recalibrate(self, name: str) -> None:
        """A changed class gets a new calibration when calibrated scores are on (the others keep theirs)."""
        if self.calibrated_scores:
            self.calibrate([name])

    def add_shots(self, name: str, images: Sequence[ImageLike] | ImageLike, boxes: Sequence[Sequence[float]],
                  max_shots: int = MAX_SHOTS) -> int:
        """Append shots to a registered class and re-encode its prototype over all of them: GLR aggregates every
        shot, so the prototype is the one ``add_class`` gives for the old and new shots together (exactly while
        the class is in memory; a class loaded from a bank file is re-encoded from its stored crops, which the file
        keeps as JPEG).

        When the class would hold more than ``max_shots``, earlier shots are dropped by ``shots_to_keep``'s rule
        (the one most like the other kept shots first; the new shots are always kept).

        Args:
            name: a registered class.
            images, boxes: as ``add_class`` (one box per image).
            max_shots: the most shots the class keeps (>= the number of new shots).

        Returns:
            The class's shot count afterwards.

        Raises:
            KeyError: no class of that name.
            ValueError: bad images or boxes (as ``add_class``), more new shots than ``max_shots``, or a class
                loaded from a bank that stored no support crops (re-register it). The class is then unchanged.
        """
        entry = next((e for e in self._bank.entries() if e.name == name), None)
        if entry is None:
            raise KeyError(f"no class named {name!r}; registered: {self.classes}")
        if entry.supports is None:
            raise ValueError(f"class {name!r} came from a bank that stored no support crops, so its shots cannot "
                             "be re-encoded with new ones; register it again with add_class(..., replace=True)")
        new_crops, new_boxes = support_shots(name, images, boxes, self.support_size, self.support_context)
        if len(new_crops) > max_shots:
            raise ValueError(f"class {name!r}: {len(new_crops)} new shots but max_shots is {max_shots}")
        crops = np.concatenate([entry.supports.crops, new_crops])
        crop_boxes = np.concatenate([np.asarray(entry.supports.boxes, np.float32), new_boxes])
        prototype, kernels = self._encode(crops, crop_boxes)
        if len(crops) > max_shots:
            keep = shots_to_keep(kernels, len(entry.supports.crops), max_shots)
            crops, crop_boxes = crops[keep], crop_boxes[keep]
            prototype, _ = self._encode(crops, crop_boxes)
        self._bank.add(name, prototype, shots=len(crops), replace=True,
                       supports=SupportCrops(np.ascontiguousarray(crops), crop_boxes), negatives=entry.negatives)
        self._recalibrate(name)
        return len(crops)

    def add_negatives(self, name: str | None, images: Sequence[ImageLike] | ImageLike,
                      boxes: Sequence[Sequence[float]], max_negatives: int = MAX_NEGATIVES) -> int:
        """Mark regions that look like class ``name`` but are not ("this is not a helmet"); ``name`` None marks
        background that guards every class, those registered later included.

        Each region is encoded alone, as a one-shot prototype, and detection runs the negatives as pseudo-classes
        in a run of their own: a detection goes when a negative that guards its class scores an overlapping box
        (IoU >= ``NEGATIVE_IOU``) with a logit at least the class's, less the negative's offset and
        ``NEGATIVE_LOGIT_MARGIN`` (``suppress_by_negatives``). A class's negative gets, as its offset, how far it
        scores the marked region below the class there, measured as detection runs them (``_shortfalls``: the
        classes and the negatives, this one among them, on the marked image) and made up as ``negative_offset``
        rules (in full up to a logit where the negative saturates on its region, 0.25 where it does not), so that
        the region marked wrong is dropped where the two saturate near 1 (a one-shot negative of the very region a
        class scores 0.9966 scores 0.9927); shared negatives have none. The offset is measured when the negative is
        added (classes, shots and negatives added later do not change it). A negative costs what a class costs at
        detection. A class keeps at most ``max_negatives``, the newest.

        A region that is one of the class's own shots (the same support crop within ``NEGATIVE_SAME_PIXELS`` mean
        levels, or a cosine of their res4 support kernels >= ``NEGATIVE_SAME_AS_SHOT``; for ``name`` None, of any
        class's) is refused: marking the class's own example wrong would suppress the class itself.

        Returns:
            The class's (or the shared set's) negative count afterwards.

        Raises:
            KeyError: no class of that name.
            ValueError: bad images or boxes (as ``add_class``), or a region that is a shot of the class. The bank
                is then unchanged.
        """
        entries = self._bank.entries()
        if name is not None and name not in self._bank:
            raise KeyError(f"no class named {name!r}; registered: {self.classes}")
        what = f"negatives of {name!r}" if name is not None else "shared negatives"
        crops, crop_boxes = support_shots(what, images, boxes, self.support_size, self.support_context)
        protos, kernels = [], []
        for i in range(len(crops)):
            p, k = self._encode(crops[i: i + 1], crop_boxes[i: i + 1])
            protos.append(p)
            kernels.append(as_array(k)[0])
        guarded = [e for e in entries if name is None or e.name == name]
        for e in guarded:
            if e.supports is None:
                continue
            shots = as_array(self._encode(e.supports.crops, e.supports.boxes)[1]).astype(np.float64)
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
        new = Negatives(ClassPrototypes.cat(protos), SupportCrops(crops, crop_boxes), np.zeros(len(protos)))
        old = self._bank.shared_negatives if name is None else next(e for e in entries if e.name == name).negatives
        merged = (Negatives.cat([old, new]) if old is not None and len(old) else new).keep_last(max_negatives)
        self._bank.set_negatives(name, merged)
        if name is not None:  # a class's negative must beat it where it was marked (shared ones guard later classes)
            try:
                images, boxes = _one_or_many(images, boxes)  # validated by support_shots above
                kept = min(len(new), len(merged))  # the newest: the last of the class's negatives
                offsets = merged.gaps().copy()
                offsets[len(merged) - kept:] = self._shortfalls(
                    name, list(images)[len(new) - kept:], np.asarray(boxes, np.float32)[len(new) - kept:], what)
            except BaseException:
                self._bank.set_negatives(name, old)  # state stays as it was
                raise
            self._bank.set_negatives(name, Negatives(merged.prototypes, merged.crops, offsets))
        for e in guarded:
            self._recalibrate(e.name)
        return len(merged)

    def _shortfalls(self, name: str, images: list[ImageLike], boxes: np.ndarray, what: str) -> np.ndarray:
        """The offsets (``negative_offset``) of class ``name``'s last ``len(images)`` negatives, each marked on its
        image at its box [K, 4]: the best box of the class in the classes' run and of the negative in the negatives'
        run at IoU >= ``NEGATIVE_IOU`` with the box, as detection runs them (the classes share their proposals, so
        the class scores the region otherwise alone); 0 where either finds no such box. Each distinct image (an
        operator often marks several boxes on one frame) is loaded and run once."""
        dset = self._detection_set()
        c = dset.names.index(name)
        mine = np.flatnonzero(dset.guards == c)[-len(images):]
        runs: dict[Any, tuple] = {}
        offsets = np.zeros(len(images))
        for k, (image, box) in enumerate(zip(images, boxes)):
            key = str(image) if isinstance(image, (str, Path)) else id(image)
            if key not in runs:
                im = load_image(image, what=f"{what} {k}")
                runs[key] = (self._run([im], dset.prototypes, CALIBRATION_FLOOR)[0],
                             self._run([im], dset.negatives, CALIBRATION_FLOOR)[0])
            best = []
            for (b, sc, lb), label in zip(runs[key], (c, mine[k])):
                hit = sc[(lb == label) & (box_iou(b, box[None])[:, 0] >= NEGATIVE_IOU)] if len(b) else sc[:0]
                best.append(float(hit.max()) if len(hit) else None)
            if best[0] is not None and best[1] is not None:
                offsets[k] = negative_offset(best[0], best[1])
        return offsets

    def clear_negatives(self, name: str | None) -> None:
        """Forget the negatives of class ``name`` (None: the shared ones)."""
        self._bank.set_negatives(name, None)

    def negative_counts(self) -> dict[str | None, int]:
        """Negatives per class, and under None the shared ones."""
        shared = self._bank.shared_negatives
        return {**{e.name: len(e.negatives) if e.negatives is not None else 0 for e in self._bank.entries()},
                None: len(shared) if shared is not None else 0}

    def bank_state(self) -> tuple[list[BankEntry], Negatives | None]:
        """Everything the bank holds (classes and shared negatives), to put back with ``restore_bank_state``."""
        return self._bank.entries(), self._bank.shared_negatives

    def restore_bank_state(self, state: tuple[list[BankEntry], Negatives | None]) -> None:
        self._bank.replace_all(list(state[0]), shared=state[1])

    def set_calibrated_scores(self, on: bool = True) -> None:
        """Report calibrated scores from now on (calibrating each class that has no calibration), or raw ones."""
        if on:
            self.calibrate([e.name for e in self._bank.entries() if e.calibration is None])
        self.calibrated_scores = on

    def calibrate(self, names: list[str] | None = None, background: Sequence[ImageLike] | None = None,
                  rate: float = CALIBRATION_BACKGROUND_RATE,
                  ignore: Sequence[Sequence[Sequence[float]]] | None = None) -> dict[str, float | None]:
        """Per-class score calibration, so that one threshold means more nearly the same for every class.

        Two ways, both a per-class logit shift (a calibrated score is ``sigmoid(logit(raw) - shift)``, monotone
        within a class, so rankings and COCO AP never change), deterministic and stored in the bank:

        - with ``background``, frames of the place that hold none of the classes (what the robot sees with nothing
          to find): the registered classes run over them together, as detection runs them, and each class's shift
          puts its ceil(``rate`` x frames)-th highest score there at the default threshold ``SCORE_THRESHOLD``, so
          at that threshold every class raises about ``rate`` false alarms per such frame; a class quiet on the
          background is not raised (shift >= 0). The frames are kept (in memory, not in the bank) for classes
          changed later. Measured the better of the two (benchmarks/calibration_rules.py, docs/results.md).
          The frames the operator boxed the classes in are frames of the place too: give them with ``ignore``, the
          boxes of the objects in each, and a detection covering half of one of them (or half-covered by it) does
          not count as a false alarm.
        - without: from the class's own shots, each left out in turn (positives: the best score of a box on the
          shot's crop at IoU >= 0.5 with its box), against its negatives' crops and the first shots of up to
          ``CALIBRATION_OTHERS`` other classes (the best score on them); the midpoint of the two means in logits
          becomes 0.5. A class with one shot, or nothing wrong to score against, stays uncalibrated (shift 0).

        Args:
            names: the classes to calibrate (None: all).
            background: [H, W, 3] images (or paths) holding none of the classes; None: the frames a previous
                call kept, if any, else the shots.
            rate: false alarms per background frame allowed at the default threshold.
            ignore: with ``background``, one list of XYXY boxes (pixels) per frame, possibly empty: the objects in
                it, whose detections are not false alarms.

        Returns:
            name -> its shift (None: left uncalibrated).
        """
        if ignore is not None and background is None:
            raise ValueError("ignore: give the background frames its boxes lie in (background=...)")
        if background is not None:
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
            self.calibration_background, self.calibration_rate = frames, float(rate)
            self.calibration_ignore = regions
        entries = self._bank.entries()
        wanted = [e for e in entries if names is None or e.name in names]
        if self.calibration_background is not None and wanted:
            out = self._background_shifts([e.name for e in wanted])
        else:
            out = {e.name: self._calibration_of(e, entries) for e in wanted}
        for name, shift in out.items():
            self._bank.set_calibration(name, shift)
        return out

    def _background_shifts(self, names: list[str]) -> dict[str, float | None]:
        """Each class's shift from the kept background frames: every class runs on them together, as detection
        runs them (a class alone fires more there than beside the others that share its proposals)."""
        frames = self.calibration_background or []
        regions = self.calibration_ignore or [np.zeros((0, 4))] * len(frames)
        dset = self._detection_set()
        scores: list[list[float]] = [[] for _ in dset.names]
        for f, ignored in zip(frames, regions):
            b, sc, lb = self._run([f], dset.prototypes, CALIBRATION_FLOOR)[0]
            alarm = ~covered(np.asarray(b, np.float64).reshape(-1, 4), ignored)
            for v, c in zip(sc[alarm].tolist(), lb[alarm].tolist()):
                scores[int(c)].append(v)
        k = max(1, int(np.ceil(self.calibration_rate * len(frames))))
        out: dict[str, float | None] = {}
        for name in names:
            mine = sorted(scores[dset.names.index(name)], reverse=True)
            if len(mine) < k:  # quiet on the background: not raised
                out[name] = 0.0
                continue
            shift = _logit(np.asarray([mine[k - 1]]))[0] - _logit(np.asarray([SCORE_THRESHOLD]))[0]
            out[name] = float(max(shift, 0.0))
        return out

    def _calibration_of(self, e: BankEntry, entries: list[BankEntry]) -> float | None:
        if e.supports is None or e.shots < 2:
            return None
        crops, boxes = e.supports.crops, np.asarray(e.supports.boxes, np.float32)
        positives = []
        for k in range(len(crops)):
            rest = [j for j in range(len(crops)) if j != k]
            proto, _ = self._encode(crops[rest], boxes[rest])
            b, sc, _ = self._run([crops[k]], proto, CALIBRATION_FLOOR)[0]
            hit = sc[box_iou(b, boxes[k: k + 1])[:, 0] >= 0.5] if len(b) else sc[:0]
            positives.append(float(hit.max()) if len(hit) else CALIBRATION_FLOOR)
        wrong = list(e.negatives.crops.crops) if e.negatives is not None else []
        wrong += [o.supports.crops[0] for o in entries if o.name != e.name and o.supports is not None
                  ][:CALIBRATION_OTHERS]
        if not wrong:
            return None
        negatives = []
        for crop in wrong:
            _, sc, _ = self._run([crop], e.prototype, CALIBRATION_FLOOR)[0]
            negatives.append(float(sc.max()) if len(sc) else CALIBRATION_FLOOR)
        return float((_logit(np.asarray(positives)).mean() + _logit(np.asarray(negatives)).mean()) / 2)

    def _run_set(self, images: list, dset: DetectionSet, score_threshold: float
                 ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The classes on ``images`` ([H, W, 3] uint8, or what the subclass's ``_run`` takes) and, in a run of
        their own, the negatives (labels N.. after the classes'):
        apart, the negatives take none of the classes' shared proposals nor their places among an image's
        ``detections_per_image``, so without a negative in play the classes' detections are what they would be
        with no negatives at all."""
        t = self._engine_threshold(dset, score_threshold)
        out = self._run(images, dset.prototypes, t)
        if dset.negatives is None:
            return out
        neg = self._run(images, dset.negatives, t)
        n = len(dset.names)
        return [(np.concatenate([b, nb]), np.concatenate([s, ns]), np.concatenate([lb, nl + n]))
                for (b, s, lb), (nb, ns, nl) in zip(out, neg)]

    def _engine_threshold(self, dset: DetectionSet, score_threshold: float) -> float:
        """The raw threshold the engine runs at: with calibrated scores, the lowest raw score that any class
        calibrates to ``score_threshold``."""
        if not self.calibrated_scores or score_threshold <= 0:
            return score_threshold
        return float(_sigmoid(_logit(np.asarray([score_threshold])) + dset.calibration).min())

    def _detection_set(self) -> DetectionSet:
        """The classes and negatives for one engine run; RuntimeError when no class is registered."""
        dset = self._bank.detection_set()
        if dset is None:
            raise RuntimeError("no class registered: call add_class(name, images, boxes) or load_classes(path) first")
        return dset

    def _detections(self, dset: DetectionSet, boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray,
                    score_threshold: float) -> Detections:
        """An engine's output over ``dset`` -> the user's Detections: the negatives applied and taken out, and with
        ``calibrated_scores`` the scores calibrated, thresholded and sorted again."""
        keep = suppress_by_negatives(boxes, scores, labels, len(dset.names), dset.guards, offsets=dset.offsets)
        boxes, scores, labels = boxes[keep], scores[keep].astype(np.float32), labels[keep].astype(np.int64)
        if not self.calibrated_scores:
            return Detections(boxes.astype(np.float32), scores, labels, list(dset.names))
        cal = _sigmoid(_logit(scores) - dset.calibration[labels]).astype(np.float32)
        order = np.argsort(-cal, kind="stable")
        order = order[cal[order] >= score_threshold]
        return Detections(boxes[order].astype(np.float32), cal[order], labels[order], list(dset.names),
                          raw_scores=scores[order])

    def class_entries(self) -> list[BankEntry]:
        """A consistent copy of the registered classes: name, prototype, shots and support crops of each."""
        return self._bank.entries()

    def replace_classes(self, entries: list[BankEntry]) -> None:
        """Make ``entries`` (e.g. an earlier ``class_entries()``) the registered classes, in their order."""
        self._bank.replace_all(list(entries))

    def class_supports(self, name: str) -> SupportCrops | None:
        """The support crops class ``name`` was encoded from ([K, S, S, 3] uint8 and [K, 4] boxes in crop pixels),
        or None for a class loaded from an older bank file that stored none. Raises KeyError for an unknown name.
        """
        for e in self._bank.entries():
            if e.name == name:
                return e.supports
        raise KeyError(f"no class named {name!r}; registered: {self.classes}")

    def remove_class(self, name: str) -> None:
        """Unregister a class. Raises KeyError if there is none of that name."""
        self._bank.remove(name)

    def save_classes(self, path: str | Path) -> None:
        """Write the class bank (safetensors, atomically), tagged with this model's fingerprint."""
        self._bank.save(path, self.fingerprint, self.model_name)

    def _bank_fingerprint(self, path: str | Path) -> str:
        """The fingerprint a bank file must carry to be loaded (a subclass may accept an older spelling)."""
        return self.fingerprint

    def load_classes(self, path: str | Path, merge: bool = False) -> None:
        """Load a class bank saved by this model: replaces the registered classes (or adds to them with ``merge``).

        Raises:
            ClassBankError: a corrupt file or one made by a different model (the bank is then unchanged).
        """
        entries, shared = ClassBank.read_bank(path, self._bank_fingerprint(path), self._bank_device,
                                              self.model_name, layout=self.prototype_layout())
        if merge:
            for e in entries:
                self._bank.add(e.name, e.prototype, e.shots, replace=True, supports=e.supports,
                               negatives=e.negatives, calibration=e.calibration)
            if shared is not None:
                mine = self._bank.shared_negatives
                self._bank.set_negatives(None, Negatives.cat([mine, shared]) if mine is not None else shared)
        else:
            self._bank.replace_all(entries, shared=shared)
