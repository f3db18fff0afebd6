"""The class half of a detector, the same whatever runs the network: registering classes from shots, appending
shots and negatives, calibrating scores, detecting, and loading and saving bank files.

``Detector`` (PyTorch engines, ``airdet.api``) and ``OnnxDetector`` (the torch-free ONNX runtime,
``airdet.runtime.onnx_detector``) both derive from ``ClassRegistry`` and differ only in the engine hooks:
``_encode`` (support crops -> prototype), ``_prepare`` (a decoded image -> what the engine takes) and ``_run_at``
(the engine at one query scale). Nothing here imports torch.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ..defaults import CALIBRATION_BACKGROUND_RATE, MAX_NEGATIVES, MAX_SHOTS, PROFILES, SCORE_THRESHOLD
from ..images import ImageLike, load_image
from ..query_scales import QueryScales, merge_scales, runtime_scales
from ..structures import ClassPrototypes, Detections, NegativeInputs, check_score_threshold
from . import calibration as calib
from .bank_file import read_bank, save_bank
from .entries import BankEntry, DetectionSet, Negatives, StoreState, SupportCrops, as_array
from .negatives import negative_inputs, negatives_win, refuse_own_shots, shortfalls
from .rivals import ranked_with_rivals
from .shots import one_or_many, shots_to_keep, support_shots
from .store import ClassStore

RawRun = list[tuple[np.ndarray, np.ndarray, np.ndarray]]  # per image: boxes [D, 4], scores [D], labels [D]


class ClassRegistry:
    """Registered classes of one model, in registration order (= the label order of detections).

    A subclass sets ``fingerprint``, ``model_name``, ``support_size``, ``support_context`` and ``query_scales`` (the
    model's test scale and any extra ones; None: one run at the model's own scale) and implements the engine
    hooks; ``_bank_device`` is where loaded prototypes go (None: numpy arrays).
    """

    fingerprint: str
    model_name: str
    support_size: int
    support_context: int
    _bank_device: Any = None
    query_scales: QueryScales | None = None

    def __init__(self) -> None:
        self._bank = ClassStore()

    # -- the engine hooks ------------------------------------------------------------------------------------------
    def _encode(self, crops: np.ndarray, boxes: np.ndarray) -> tuple[ClassPrototypes, np.ndarray]:
        """Support crops [K, S, S, 3] uint8 and boxes [K, 4] (crop pixels) -> (the class's prototype, each shot's
        res4 RPN kernel [K, C4], which ``add_shots``' rule compares)."""
        raise NotImplementedError

    def prototype_layout(self) -> dict[str, tuple[int, ...]]:
        """Bank tensor name -> the shape of one class's row: what bank files are checked against."""
        raise NotImplementedError

    def _prepare(self, image: np.ndarray) -> Any:  # a decoded [H, W, 3] uint8 image -> what _run_at takes
        return image

    def _run_at(self, images: list, prototypes: ClassPrototypes, score_threshold: float,
                size: tuple[int, int] | None, negatives: NegativeInputs | None = None) -> list[tuple]:
        """The engine on ``_prepare``d images (or [H, W, 3] uint8 ones) and the given prototypes, the query resized
        to ``size`` (short side, long-side cap; None: the model's own): per image (boxes [D, 4] in its pixels,
        scores [D], labels [D] indexing the prototypes), by score, and with ``negatives`` (negative_logits [D],
        class_logits [D]) after them (``AirDet.score_negatives``); nothing dropped, no calibration."""
        raise NotImplementedError

    # -- raw runs: the seam benchmarks measure at --------------------------------------------------------------
    def run_at(self, images: list, prototypes: ClassPrototypes, score_threshold: float,
               size: tuple[int, int] | None = None) -> RawRun:
        """The engine at one query scale (``size``: (short side, long-side cap); None: the model's own), raw: no
        negatives, no calibration, no other scale."""
        return self._run_at(images, prototypes, score_threshold, size)

    def _scale_run(self, images: list, prototypes: ClassPrototypes, score_threshold: float,
                   size: tuple[int, int] | None, negatives: NegativeInputs | None) -> RawRun:
        out = self._run_at(images, prototypes, score_threshold, size, negatives)
        return out if negatives is None else [(b[k], s[k], lb[k]) for b, s, lb, neg, own in out
                                              for k in [~negatives_win(neg, own)]]

    def run(self, images: list, prototypes: ClassPrototypes, score_threshold: float,
            negatives: NegativeInputs | None = None) -> RawRun:
        """The engine at the model's scale and, with ``query_scales``' extra sizes, at each of them, merged per
        class (``airdet.query_scales.merge_scales``); with ``negatives`` the detections they win dropped at each
        scale (``airdet.classes.negatives``); no calibration."""
        base = self._scale_run(images, prototypes, score_threshold, None, negatives)
        qs = self.query_scales
        if qs is None or not qs.extra:
            return base
        extra = [self._scale_run(images, prototypes, score_threshold, size, negatives) for size in qs.sizes()]
        out = []
        for i, im in enumerate(images):
            h, w = (im.shape[:2] if isinstance(im, np.ndarray) else tuple(im.shape[-2:]))
            out.append(merge_scales([base[i]] + [e[i] for e in extra], qs, int(h), int(w)))
        return out

    def detection_set(self) -> DetectionSet:
        """The classes and negatives one detection runs (stacked, cached); RuntimeError without a class."""
        dset = self._bank.detection_set()
        if dset is None:
            raise RuntimeError("no class registered: call add_class(name, images, boxes) or load_classes(path) first")
        return dset

    # -- query scales ------------------------------------------------------------------------------------------
    def set_query_scales(self, extra_sizes: Sequence[int] = (), max_box: float = 0.0, min_box: float = 0.0) -> None:
        """Detect at the model's test scale and at each short side of ``extra_sizes`` too, merged per class; an
        extra scale keeps only the detections under ``max_box`` px and at least ``min_box`` px (sqrt(w * h) at the
        model's own scale; 0: no bound). ``set_query_scales()`` goes back to one scale. The config's
        ``model.input.extra_test_*``; classes, negatives and calibration all run at these scales."""
        if self.query_scales is None:
            raise RuntimeError("this detector has no test scale to add to")
        self.query_scales = dataclasses.replace(self.query_scales, extra=tuple(int(s) for s in extra_sizes),
                                                max_box=float(max_box), min_box=float(min_box))

    def set_profile(self, name: str) -> None:
        """A named setting (``airdet.defaults.PROFILES``, config overrides of the query scales): "fast" (one pass
        at the model's scale), "near" (a second pass at 288 px: objects that fill the frame) or "accurate" (a
        second pass at 720 px: small objects), merged. ValueError for another name."""
        if name not in PROFILES:
            raise ValueError(f"unknown profile {name!r}; choose from {sorted(PROFILES)}")
        self.apply_overrides(PROFILES[name])

    def apply_overrides(self, overrides: Sequence[str]) -> None:
        """Dotted ``key=value`` config overrides on an opened detector, checked as ``--set`` checks them: the keys
        detection reads at run time (``airdet.query_scales.RUNTIME_KEYS``: the query scales, the rival classes'
        rule), which exported graphs take too; the others are baked into the model or its graphs (give them when it is built or exported).

        Raises:
            ConfigError: an unknown key, a bad value, or a key that is not a run-time one.
        """
        self.query_scales = runtime_scales(overrides, self.query_scales)

    # -- classes -------------------------------------------------------------------------------------------------
    @property
    def classes(self) -> list[str]:
        """Registered class names, in registration order (= the label order of detections)."""
        return self._bank.names

    @contextmanager
    def _all_or_nothing(self) -> Iterator[None]:
        """Everything the bank holds is put back as it was when the block raises (a re-calibration included)."""
        before = self._bank.state()
        try:
            yield
        except BaseException:
            self._bank.restore(before)
            raise

    def bank_state(self) -> StoreState:  # everything the bank holds, for restore_bank_state
        return self._bank.state()

    def restore_bank_state(self, state: StoreState) -> None:
        self._bank.restore(state)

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
        with self._all_or_nothing():
            self._bank.add(name, prototype, shots=len(crops), replace=replace,
                           supports=SupportCrops(crops, crop_boxes))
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
        keeps as JPEG). When the class would hold more than ``max_shots``, earlier shots are dropped by
        ``shots_to_keep``'s rule (the one most like the other kept shots first; the new shots are always kept).

        Returns:
            The class's shot count afterwards.

        Raises:
            KeyError: no class of that name.
            ValueError: bad images or boxes (as ``add_class``), more new shots than ``max_shots``, or a class
                loaded from a bank that stored no support crops (re-register it). The class is then unchanged.
        """
        entry = self._bank.entry(name)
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
        with self._all_or_nothing():
            self._bank.add(name, prototype, shots=len(crops), replace=True,
                           supports=SupportCrops(np.ascontiguousarray(crops), crop_boxes), negatives=entry.negatives)
            self._recalibrate(name)
        return len(crops)

    def add_negatives(self, name: str | None, images: Sequence[ImageLike] | ImageLike,
                      boxes: Sequence[Sequence[float]], max_negatives: int = MAX_NEGATIVES) -> int:
        """Mark regions that look like class ``name`` but are not ("this is not a helmet"); ``name`` None marks
        background that guards every class, those registered later included. Each region is encoded alone, as a
        one-shot prototype, and scored on the detections of the classes it guards, on their own boxes; a detection
        goes where a negative scores its box about as high as its class does (the rule, the offsets and why:
        ``airdet.classes.negatives``). A region that is one of the class's own shots is refused. A class keeps at
        most ``max_negatives``, the newest. A negative costs one relation-head row per detection it guards, not a
        pass of its own.

        Returns:
            The class's (or the shared set's) negative count afterwards.

        Raises:
            KeyError: no class of that name.
            ValueError: bad images or boxes (as ``add_class``), or a region that is a shot of the class. The bank
                is then unchanged.
        """
        entries = self._bank.entries()
        if name is not None:
            self._bank.entry(name)
        what = f"negatives of {name!r}" if name is not None else "shared negatives"
        crops, crop_boxes = support_shots(str(name), images, boxes, self.support_size, self.support_context,
                                          what=what, item="region")
        protos, kernels = [], []
        for i in range(len(crops)):
            p, k = self._encode(crops[i: i + 1], crop_boxes[i: i + 1])
            protos.append(p)
            kernels.append(as_array(k)[0])
        guarded = [e for e in entries if name is None or e.name == name]
        refuse_own_shots(what, crops, kernels, guarded, self._encode)
        new = Negatives(ClassPrototypes.cat(protos), SupportCrops(crops, crop_boxes), np.zeros(len(protos)))
        old = self._bank.shared_negatives if name is None else next(e for e in entries if e.name == name).negatives
        merged = (Negatives.cat([old, new]) if old is not None and len(old) else new).keep_last(max_negatives)
        with self._all_or_nothing():
            self._bank.set_negatives(name, merged)
            if name is not None:  # a class's negative must beat it where it was marked (shared ones guard later)
                images, boxes = one_or_many(images, boxes)  # validated by support_shots above
                kept = min(len(new), len(merged))  # the newest: the last of the class's negatives
                offsets = merged.gaps().copy()
                offsets[len(merged) - kept:] = shortfalls(
                    self._run_at, self.detection_set(), name, list(images)[len(new) - kept:],
                    np.asarray(boxes, np.float32)[len(new) - kept:], what)
                self._bank.set_negatives(name, Negatives(merged.prototypes, merged.crops, offsets))
            for e in guarded:
                self._recalibrate(e.name)
        return len(merged)

    def clear_negatives(self, name: str | None) -> None:  # None: the shared ones
        self._bank.set_negatives(name, None)

    def negative_counts(self) -> dict[str | None, int]:  # per class, and under None the shared ones
        shared = self._bank.shared_negatives
        return {**{e.name: len(e.negatives) if e.negatives is not None else 0 for e in self._bank.entries()},
                None: len(shared) if shared is not None else 0}

    def class_entries(self) -> list[BankEntry]:
        """A consistent copy of the registered classes: name, prototype, shots and support crops of each."""
        return self._bank.entries()

    def replace_classes(self, entries: list[BankEntry]) -> None:  # e.g. an earlier class_entries(), in order
        self._bank.replace_all(list(entries))

    def class_supports(self, name: str) -> SupportCrops | None:
        """Class ``name``'s support crops (None: an older bank stored none); KeyError for an unknown name."""
        return self._bank.entry(name).supports

    def remove_class(self, name: str) -> None:  # KeyError if there is none of that name
        self._bank.remove(name)

    # -- calibration -----------------------------------------------------------------------------------------------
    @property
    def calibrated_scores(self) -> bool:
        """Whether detections report per-class calibrated scores (``calibrate``; off by default); the model's own
        scores stay in ``Detections.raw_scores`` when on."""
        return self._bank.calibration.on

    @calibrated_scores.setter
    def calibrated_scores(self, on: bool) -> None:
        self._bank.calibration.on = bool(on)

    @property
    def calibration_background(self) -> list[np.ndarray] | None:  # the frames calibrate(background=...) kept
        return self._bank.calibration.background

    def set_calibrated_scores(self, on: bool = True) -> None:
        """Report calibrated scores from now on (calibrating each class without one), or raw ones; all or nothing."""
        with self._all_or_nothing():
            if on:
                self.calibrate([e.name for e in self._bank.entries() if e.calibration is None])
            self.calibrated_scores = on

    def calibrate(self, names: list[str] | None = None, background: Sequence[ImageLike] | None = None,
                  rate: float = CALIBRATION_BACKGROUND_RATE,
                  ignore: Sequence[Sequence[Sequence[float]]] | None = None) -> dict[str, float | None]:
        """Per-class score calibration, so that one threshold means more nearly the same for every class: a
        per-class logit shift (a calibrated score is ``sigmoid(logit(raw) - shift)``, monotone within a class: its
        ranking stays, only the rival classes' rule compares classes), deterministic and stored in the bank. Two ways
        (``airdet.classes.calibration``):

        - with ``background``, frames of the place that hold none of the classes (what the robot sees with nothing
          to find): every class runs over them together, as detection runs them (the negatives applied: a false
          alarm a negative removes is none), and each class's shift lets it raise about ``rate`` false
          alarms per such frame at the default threshold ``SCORE_THRESHOLD`` (``background_shifts``; a quiet class
          is not raised). The frames are kept (in memory, not in the bank) for classes changed later. Frames the
          operator boxed the classes in are frames of the place too: give their objects' boxes with ``ignore``, and
          a detection covering half of one of them (or half-covered by it) is no false alarm.
        - without: from the class's own shots, each left out in turn, against its negatives' crops and other
          classes' first shots (``shots_shift``; None: too few to calibrate from).

        Args:
            names: the classes to calibrate (None: all).
            background: [H, W, 3] images (or paths) holding none of the classes; None: the frames a previous
                call kept, if any, else the shots.
            rate: false alarms per background frame allowed at the default threshold.
            ignore: with ``background``, one list of XYXY boxes (pixels) per frame, possibly empty.

        Returns:
            name -> its shift (None: left uncalibrated); all or nothing.
        """
        if ignore is not None and background is None:
            raise ValueError("ignore: give the background frames its boxes lie in (background=...)")
        with self._all_or_nothing():
            state = self._bank.calibration
            if background is not None:
                frames, regions = calib.background_frames(background, rate, ignore)
                state.background, state.rate, state.ignore = frames, float(rate), regions
            entries = self._bank.entries()
            wanted = [e for e in entries if names is None or e.name in names]
            if state.background is not None and wanted:  # as detection runs: the negatives applied
                out = calib.background_shifts(self._as_detected, self.detection_set(), state.background,
                                              state.ignore, state.rate, [e.name for e in wanted])
            else:
                out = {e.name: calib.shots_shift(self._encode, self.run, e, entries) for e in wanted}
            for name, shift in out.items():
                self._bank.set_calibration(name, shift)
        return out

    # -- detection -------------------------------------------------------------------------------------------------
    def detect(self, image: ImageLike, score_threshold: float = SCORE_THRESHOLD) -> Detections:
        """Detect every registered class in one image.

        Args:
            image: path, PIL image or HWC array (converted like supports).
            score_threshold: keep detections scoring at least this, in [0, 1] (0 keeps every detection the
                model makes, up to ``model.head.detections_per_image``).

        Returns:
            Detections with boxes XYXY in the image's pixels, sorted by score.
        """
        return self.detect_batch([image], score_threshold)[0]

    def detect_batch(self, images: Sequence[ImageLike], score_threshold: float = SCORE_THRESHOLD) -> list[Detections]:
        """``detect`` for several images at once (an empty list gives an empty list). Raises ValueError for an
        undecodable image or a threshold outside [0, 1], RuntimeError when no class is registered."""
        check_score_threshold(score_threshold)
        if images is None or isinstance(images, (str, bytes)) or not isinstance(images, Sequence):
            raise ValueError(f"images: expected a list of images, got {type(images).__name__}")
        prepared = [self._prepare(load_image(im, what=f"query image {i}")) for i, im in enumerate(images)]
        return self._detect_prepared(prepared, float(score_threshold))

    def _detect_prepared(self, images: list, score_threshold: float) -> list[Detections]:
        dset = self.detection_set()
        if not images:
            return []
        t = calib.engine_threshold(dset, score_threshold) if self.calibrated_scores else score_threshold
        return [self._detections(dset, b, s, lb, score_threshold) for b, s, lb in self._run_set(images, dset, t)]

    def _run_set(self, images: list, dset: DetectionSet, t: float) -> RawRun:
        """The classes on ``images`` at the raw engine threshold ``t``, each detection a negative wins dropped: the
        negatives are scored on the classes' own detections, so they take none of the classes' proposals nor their
        places among an image's ``detections_per_image``."""
        return self.run(images, dset.prototypes, t, negative_inputs(dset))

    def _as_detected(self, images: list, _prototypes: Any, t: float) -> RawRun:
        """The registered classes on ``images`` as detection runs them, the negatives applied, raw scores down to
        ``t``: what calibration measures (a ``run`` callable of ``airdet.classes.calibration``)."""
        return self._run_set(images, self.detection_set(), t)

    def shots_below(self, names: list[str] | None = None, score_threshold: float = SCORE_THRESHOLD
                    ) -> dict[str, tuple[int, int]]:
        """For each class with stored crops (``names``: those only): (how many of its own shots its calibration takes
        under ``score_threshold``, how many it detects uncalibrated): ``airdet.classes.calibration.shots_below``."""
        return calib.shots_below(self._as_detected, self.detection_set(), self._bank.entries(), names,
                                 score_threshold)

    def _detections(self, dset: DetectionSet, boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray,
                    score_threshold: float) -> Detections:
        """An engine's output over ``dset`` (the negatives applied) -> the user's Detections: with
        ``calibrated_scores`` the scores calibrated, then the rival classes' rule on the scores so reported
        (``airdet.classes.rivals``; ``query_scales.rival_factor``), thresholded and sorted again."""
        scores, labels, boxes = scores.astype(np.float32), labels.astype(np.int64), boxes.astype(np.float32)
        raw = scores
        if self.calibrated_scores:
            order, cal = calib.calibrated(scores, labels, dset.calibration, score_threshold)
            boxes, scores, labels, raw = boxes[order], cal[order], labels[order], raw[order]
        if self.query_scales is not None:
            boxes, scores, labels, raw = ranked_with_rivals(boxes, scores, labels, raw, self.query_scales.rival_factor,
                                                            self.query_scales.rival_iou, score_threshold)
        return Detections(boxes, scores, labels, list(dset.names),
                          raw_scores=raw if self.calibrated_scores else None)

    # -- bank files ------------------------------------------------------------------------------------------------
    def save_classes(self, path: str | Path) -> None:
        """Write the class bank (safetensors, atomically), tagged with this model's fingerprint."""
        save_bank(path, self._bank.entries(), self._bank.shared_negatives, self.fingerprint, self.model_name)

    def _bank_fingerprint(self, path: str | Path) -> str:
        """The fingerprint a bank file must carry to be loaded (a subclass may accept an older spelling)."""
        return self.fingerprint

    def load_classes(self, path: str | Path, merge: bool = False, verify: bool = True) -> None:
        """Load a class bank saved by this model: replaces the registered classes (or adds to them with ``merge``);
        ``verify=False`` loads a file that records no SHA-256 of its contents. Raises ClassBankError for a corrupt
        file or one made by a different model (the bank is then unchanged)."""
        entries, shared = read_bank(path, self._bank_fingerprint(path), self._bank_device, self.model_name,
                                    layout=self.prototype_layout(), verify=verify)
        if not merge:
            self._bank.replace_all(entries, shared=shared)
            return
        with self._all_or_nothing():
            for e in entries:
                self._bank.add(e.name, e.prototype, e.shots, replace=True, supports=e.supports,
                               negatives=e.negatives, calibration=e.calibration)
            if shared is not None:
                mine = self._bank.shared_negatives
                self._bank.set_negatives(None, Negatives.cat([mine, shared]) if mine is not None else shared)
