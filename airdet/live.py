"""A detector in service: its classes persisted to a bank file after every change, all or nothing, and the frames
shots were boxed on kept for calibration. The console, the ROS node and ``airdet classes`` are transports over
``LiveDetector``: they translate requests into its verbs and define none of their own.

    >>> live = LiveDetector(Detector.from_pretrained(), bank="site.classes")   # loads the bank if it exists
    >>> live.add_class("helmet", [frame], [[10, 20, 110, 200]])               # saved before it returns
    >>> live.calibrate()                      # on the frames the shots were boxed on, their objects left out
    >>> live.detect(next_frame).names
"""
from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from PIL import Image

from .classes.bank_file import check_bank_path
from .classes.bank_undo import bank_bytes, keep_for_undo
from .defaults import (ACCURATE_SHORT_SIDE, CALIBRATION_FRAMES, CALIBRATION_SHOT_FRAMES_RATE, MAX_SHOTS,
                       NEGATIVE_IOU, SCORE_THRESHOLD)
from .images import ImageLike
from .structures import Detections

T = TypeVar("T")
# The frames kept for calibration are shrunk to the accurate profile's largest query scale (detection shrinks
# them further): 60 frames of a 1080p camera hold 170 MB, not 370.
SHOT_FRAME_SIDE = ACCURATE_SHORT_SIDE
# ... and to at most this many pixels (a 720 x 65,000 panorama upload would keep 140 MB a frame), so that the kept
# frames stay under about 0.5 GB whatever is uploaded.
SHOT_FRAME_PIXELS = 2_500_000
# The most classes a live detector takes: each costs its prototype at every frame; a request beyond is refused.
MAX_LIVE_CLASSES = 1000


class BankSaveError(OSError):
    """The class bank could not be written; the detector's classes were put back as they were."""


@dataclass
class CalibrationReport:
    """What a calibration did: each class's shift, the frames it ran on, and for each class (how many of its own
    shots the calibration takes under the default threshold, how many it detected there before: ``ClassRegistry.
    shots_below``): a class calibrated past its own examples will miss them in the field, and says so."""

    shifts: dict[str, float | None]
    frames: int
    shots_below: dict[str, tuple[int, int]]

    @property
    def warnings(self) -> list[str]:
        return [f"{name}: calibrated (shift {self.shifts.get(name) or 0:.2f}), {lost} of the {raw} shots it detected "
                f"at {SCORE_THRESHOLD} score under it, so detections like its own examples would be lost: calibrate "
                "at a higher rate, or add shots" for name, (lost, raw) in self.shots_below.items() if lost]

    def to_json(self) -> dict:
        return {"frames": self.frames, "shifts": self.shifts,
                "shots_below": {n: {"lost": lost, "detected": raw} for n, (lost, raw) in self.shots_below.items()},
                "warnings": self.warnings}


class ShotFrames:
    """The frames shots were boxed on in this run, each with its boxes: frames of the place whose boxed objects are
    left out, what ``calibrate(background=..., ignore=...)`` takes.

    A frame given again (the same pixels: the console uploads a frame once per box on it) gathers its boxes in one
    entry. The newest ``max_frames`` are kept, in memory only, each shrunk to a short side of at most
    ``short_side``.
    """

    def __init__(self, max_frames: int = CALIBRATION_FRAMES, short_side: int = SHOT_FRAME_SIDE) -> None:
        if max_frames < 1 or short_side < 1:
            raise ValueError(f"max_frames and short_side must be at least 1, got {max_frames}, {short_side}")
        self.max_frames, self.short_side = max_frames, short_side
        self._frames: OrderedDict[bytes, tuple[np.ndarray, float, list[list[float]]]] = OrderedDict()

    def record(self, images: list[np.ndarray], boxes: list[list[float]]) -> None:
        """Keep each [H, W, 3] uint8 image with its XYXY box (pixels), one box per image (as ``add_class``)."""
        for image, box in zip(images, boxes):
            image = np.ascontiguousarray(image)
            h = hashlib.blake2b(str(image.shape).encode(), digest_size=16)
            h.update(image.data)
            key = h.digest()
            if key not in self._frames:
                self._frames[key] = (*self._shrunk(image), [])
            frame, scale, kept = self._frames[key]
            box = [float(v) * scale for v in box]
            if box not in kept:
                kept.append(box)
            self._frames.move_to_end(key)
            while len(self._frames) > self.max_frames:
                self._frames.popitem(last=False)

    def _shrunk(self, image: np.ndarray) -> tuple[np.ndarray, float]:
        """A copy of ``image`` (the caller may reuse its buffer) with a short side of at most ``short_side`` and at
        most ``SHOT_FRAME_PIXELS`` pixels."""
        h, w = image.shape[:2]
        scale = min(1.0, self.short_side / min(h, w), (SHOT_FRAME_PIXELS / (h * w)) ** 0.5)
        if scale == 1.0:
            return image.copy(), 1.0
        size = (max(1, round(image.shape[1] * scale)), max(1, round(image.shape[0] * scale)))
        return np.asarray(Image.fromarray(image).resize(size, Image.BILINEAR)), scale

    def __len__(self) -> int:
        return len(self._frames)

    def frames(self) -> tuple[list[np.ndarray], list[list[list[float]]]]:
        """(frames, each frame's boxes in its own pixels), oldest first."""
        return [f for f, _, _ in self._frames.values()], [list(b) for _, _, b in self._frames.values()]


class LiveDetector:
    """A detector whose classes change while it runs, each change saved to ``bank`` before the verb returns.

    Every verb runs under one lock (detection and changes never overlap) and is all or nothing: when the change or
    the save fails, the classes, their negatives and calibrations and the score mode are put back as they were, so
    memory always agrees with the file.

    Args:
        detector: a ``Detector``, an ``OnnxDetector`` or a classical baseline (classes only: no negatives or
            calibration).
        bank: the bank file (loaded when it exists; None: nothing is persisted).
        calibrated_scores: report calibrated scores from the start (a class without a calibration is calibrated
            from its shots).

    Raises:
        IsADirectoryError: ``bank`` is a folder.
        ClassBankError: the bank is damaged or another model's.
    """

    def __init__(self, detector: Any, bank: str | Path | None = None, calibrated_scores: bool = False) -> None:
        self.detector = detector
        self.bank = Path(bank) if bank else None
        self.shot_frames = ShotFrames()
        self.lock = threading.RLock()
        self._last: tuple[str, Any] | None = None  # (what the last change did, the bank state before it)
        if self.bank is not None:
            check_bank_path(self.bank, create=True)
            if self.bank.exists():
                detector.load_classes(self.bank)
        if calibrated_scores:
            self.set_calibrated_scores(True)

    @property
    def classes(self) -> list[str]:
        return self.detector.classes

    def detect(self, image: ImageLike, score_threshold: float = SCORE_THRESHOLD) -> Detections:
        with self.lock:
            return self.detector.detect(image, score_threshold=score_threshold)

    # -- the verbs -------------------------------------------------------------------------------------------------
    def add_class(self, name: str, images: list, boxes: list, replace: bool = False) -> list[str]:
        """Register ``name`` from one box per image (``Detector.add_class``); returns the classes afterwards.
        ValueError beyond ``MAX_LIVE_CLASSES`` classes."""
        self._room_for([name], replace)
        self._change(lambda: self.detector.add_class(name, images, boxes, replace=replace),
                     f"{'replace' if replace and name in self.classes else 'add'} class {name!r}")
        self._record(images, boxes)
        return self.classes

    def add_classes(self, plan: Sequence[tuple[str, list, list]], replace: bool = False,
                    progress: bool = False) -> list[tuple[str, int]]:
        """Register several classes, (name, images, boxes) each, in one change (``airdet classes add
        --from-coco``): every class or none. Returns (name, shots) per class."""
        from tqdm import tqdm

        self._room_for([name for name, _, _ in plan], replace)

        def change() -> list[tuple[str, int]]:
            for name, images, boxes in tqdm(plan, desc="registering classes", unit="class", disable=not progress):
                self.detector.add_class(name, images, boxes, replace=replace)
            return [(name, len(images)) for name, images, _ in plan]

        return self._change(change, f"add {len(plan)} class{'es' if len(plan) != 1 else ''}")

    def add_shots(self, name: str, images: list, boxes: list, max_shots: int = MAX_SHOTS) -> int:
        """Append shots to class ``name`` (``Detector.add_shots``); returns its shot count afterwards."""
        shots = self._change(lambda: self.detector.add_shots(name, images, boxes, max_shots=max_shots),
                             f"add {len(images)} shot{'s' if len(images) != 1 else ''} to {name!r}")
        self._record(images, boxes)
        return shots

    def add_negatives(self, name: str | None, images: list, boxes: list) -> int:
        """Regions that look like class ``name`` but are not (None: every class; ``Detector.add_negatives``);
        returns the negative count afterwards."""
        self._calibrating()
        whose = repr(name) if name is not None else "every class"
        return self._change(lambda: self.detector.add_negatives(name, images, boxes),
                            f"add {len(images)} negative{'s' if len(images) != 1 else ''} to {whose}")

    def mark_wrong(self, name: str | None, images: list, boxes: list,
                   score_threshold: float = SCORE_THRESHOLD) -> dict[str, int]:
        """The operator's "wrong" on every transport: ``add_negatives``, then ``still_detected`` at the transport's
        threshold. Returns ``{"negatives": count afterwards, "still_detected": marked boxes still covered}``."""
        with self.lock:
            count = self.add_negatives(name, images, boxes)
            return {"negatives": count, "still_detected": self.still_detected(name, images, boxes, score_threshold)}

    def still_detected(self, name: str | None, images: list, boxes: list,
                       score_threshold: float = SCORE_THRESHOLD) -> int:
        """How many of the regions just marked wrong (one box per image) a detection of ``name`` (None: of any
        class) still covers at IoU >= ``NEGATIVE_IOU``: what the answer to "wrong" reports (0: every marked box
        gone)."""
        from .classes.measures import box_iou

        left = 0
        with self.lock:
            for image, box in zip(images, boxes):
                d = self.detector.detect(image, score_threshold=score_threshold)
                mine = np.asarray([name is None or n == name for n in d.names], bool)
                if mine.any():
                    left += int((box_iou(d.boxes_xyxy[mine], np.asarray([box], np.float32))[:, 0]
                                 >= NEGATIVE_IOU).any())
        return left

    def remove_class(self, name: str) -> list[str]:
        """Unregister ``name`` (the other classes keep their calibrations); returns the classes left."""
        self._change(lambda: self.detector.remove_class(name), f"remove class {name!r}")
        return self.classes

    def calibrate(self, rate: float = CALIBRATION_SHOT_FRAMES_RATE, background: Sequence[ImageLike] = (),
                  ignore: Sequence[Sequence[Sequence[float]]] | None = None) -> CalibrationReport:
        """Calibrate every class's scores (``Detector.calibrate``) against the frames shots were boxed on in this
        run, their boxed objects left out, and ``background`` (frames or paths; ``ignore``: per frame the boxes of
        objects in it, None: it holds none of the classes); calibrated scores are on from then on.

        Returns:
            Each class's shift, the number of frames calibrated on, and how many of each class's own shots it would
            no longer detect at the default threshold (with a warning per class that would miss some).

        Raises:
            ValueError: no class, no frame to calibrate on, a bad rate, or a detector without calibration.
        """
        self._calibrating()
        if not self.classes:
            raise ValueError("no class registered: nothing to calibrate")
        frames, boxes = self.shot_frames.frames()
        background = list(background)
        if ignore is not None and len(ignore) != len(background):
            raise ValueError(f"ignore: one list of boxes per background frame ({len(background)}), got {len(ignore)}")
        frames, boxes = frames + background, boxes + (list(ignore) if ignore is not None else [[]] * len(background))
        if not frames:
            raise ValueError("nothing to calibrate on: box the classes' shots on frames in this run, or give frames "
                             "that hold none of the classes (a saved bank: `airdet classes calibrate`)")

        def change() -> dict[str, float | None]:
            shifts = self.detector.calibrate(background=frames, rate=rate, ignore=boxes)
            self.detector.set_calibrated_scores(True)
            return shifts

        shifts = self._change(change, "calibrate")
        with self.lock:
            return CalibrationReport(shifts, len(frames), self.detector.shots_below())

    def set_calibrated_scores(self, on: bool) -> None:
        """Report calibrated scores (a class without a calibration is calibrated from its shots) or raw ones."""
        if not hasattr(self.detector, "set_calibrated_scores"):
            if on:
                self._calibrating()
            return
        self._change(lambda: self.detector.set_calibrated_scores(on), None)  # a setting, not a change to undo

    @property
    def calibrated_scores(self) -> bool:
        return bool(getattr(self.detector, "calibrated_scores", False))

    # -- all or nothing --------------------------------------------------------------------------------------------
    def _change(self, change: Callable[[], T], what: str | None) -> T:
        """``change()``, then the save; when either fails, everything the detector's bank holds is put back. On
        success the state before it is kept for ``undo`` (one change deep)."""
        with self.lock:
            before = self.detector.bank_state()
            on_disk = bank_bytes(self.bank) if self.bank is not None and what is not None else None
            try:
                out = change()
                if self.bank is not None and what is not None:
                    self._keep_for_undo(on_disk)
                self.persist()
            except BaseException:
                self.detector.restore_bank_state(before)
                raise
            if what is not None:
                self._last = (what, before)
            return out

    def undo(self) -> str:
        """Put the classes back as they were before the last change (saved as any change is) and return what was
        undone; a second undo redoes it. The operator's way back from a wrong "right", "wrong" or replace.

        Raises:
            ValueError: no change to undo in this run.
        """
        with self.lock:
            if self._last is None:
                raise ValueError("nothing to undo: no class was changed in this run")
            what, before = self._last
            now = self.detector.bank_state()
            on_disk = bank_bytes(self.bank) if self.bank is not None else None
            self.detector.restore_bank_state(before)
            try:
                if self.bank is not None:
                    self._keep_for_undo(on_disk)  # `airdet classes undo` redoes it, as a second undo here would
                self.persist()
            except BaseException:
                self.detector.restore_bank_state(now)
                raise
            self._last = (f"undo of: {what}", now)
            return what

    def persist(self) -> None:
        """Save the classes to the bank file atomically (nowhere without one); with no class left, remove the file.

        Raises:
            BankSaveError: the file could not be written or removed (naming the file and the reason).
        """
        if self.bank is None:
            return
        try:
            if self.detector.classes:
                self.detector.save_classes(self.bank)
            elif self.bank.exists():
                self.bank.unlink()  # an empty bank is no file
        except OSError as e:
            raise BankSaveError(f"could not save the class bank {self.bank}: {e.strerror or e}; nothing was "
                                "changed") from e

    def _keep_for_undo(self, on_disk: bytes | None) -> None:
        """The bank file as it was before this change, for ``airdet classes undo`` (written before the change is
        saved: when either write fails nothing is changed, and the undo then puts back what is on disk)."""
        try:
            keep_for_undo(self.bank, on_disk)
        except OSError as e:
            raise BankSaveError(f"could not save the class bank's undo file beside {self.bank}: {e.strerror or e}; "
                                "nothing was changed") from e

    def _room_for(self, names: list[str], replace: bool) -> None:
        new = [n for n in names if not (replace and n in self.classes)]
        if len(self.classes) + len(new) > MAX_LIVE_CLASSES:
            raise ValueError(f"{len(self.classes)} classes are registered and {len(new)} more would pass the limit "
                             f"of {MAX_LIVE_CLASSES}: remove classes first")

    def _record(self, images: list, boxes: list) -> None:
        if all(isinstance(im, np.ndarray) for im in images):  # decoded frames (a transport's), not files
            self.shot_frames.record(images, boxes)

    def _calibrating(self) -> None:
        if not hasattr(self.detector, "calibrate"):
            raise ValueError(f"{type(self.detector).__name__} has no negatives or score calibration (a classical "
                             "baseline)")
