"""The ROS node's core without ROS: frames in (newest wins), detections out, classes added from the last frame or
an image, the bank saved atomically after every change. The rospy wrapper (``node.py``) and any rclpy node only
translate messages to these calls.

Mapping to ROS 2 (rclpy): subscribe the image topic with a QoS depth of 1 and call ``submit``; run ``step`` in a
timer or a thread and publish what it returns; the add / remove / list commands map to the same JSON topics (or to
services) calling ``add_class`` / ``remove_class`` / ``classes``.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..defaults import CALIBRATION_SHOT_FRAMES_RATE, SCORE_THRESHOLD
from ..slot import FrameSlot
from ..api import Detector
from ..bank_tools import (ShotFrames, add_negatives_and_persist, add_and_persist, calibrate_and_persist,
                          change_and_persist, remove_and_persist, set_calibrated_scores_and_persist)
from ..images import load_image
from ..structures import Detections
from ..visualize import draw_detections


@dataclass
class Processed:
    """One processed frame: the detections and the annotated image, with what came with the frame."""

    detections: Detections
    annotated: np.ndarray
    stamp: Any
    frame_id: str
    ms: float


@dataclass
class Stats:
    received: int = 0
    processed: int = 0
    dropped: int = 0
    ms_total: float = 0.0
    started: float = field(default_factory=time.time)

    def as_dict(self, classes: list[str]) -> dict[str, Any]:
        return {"received": self.received, "processed": self.processed, "dropped": self.dropped,
                "ms_per_frame": round(self.ms_total / self.processed, 2) if self.processed else 0.0,
                "classes": classes, "uptime_s": round(time.time() - self.started, 1)}


class DetectorNode:
    """Transport-free node.

    Args:
        detector: the detector (its classes are loaded from ``bank`` when that file exists).
        bank: where the classes are saved after every change (None: not saved).
        score_threshold: reported detections score at least this.
        calibrated_scores: report calibrated scores from the start (the bank's calibrations; a class without one
            is calibrated from its shots); ``calibrate`` turns them on too.
    """

    def __init__(self, detector: Detector, bank: str | Path | None = None, score_threshold: float = SCORE_THRESHOLD,
                 calibrated_scores: bool = False) -> None:
        self.detector = detector
        self.bank = Path(bank) if bank else None
        self.score_threshold = score_threshold
        self.stats = Stats()
        self.shot_frames = ShotFrames()  # the frames shots were boxed on, for calibrate
        self._slot: FrameSlot[tuple[np.ndarray, Any, str]] = FrameSlot()
        self._last_frame: np.ndarray | None = None
        self._model = threading.Lock()  # detect and add_class never run at once
        if self.bank and self.bank.exists():
            detector.load_classes(self.bank)
        if calibrated_scores:
            set_calibrated_scores_and_persist(detector, self.bank, True)

    def submit(self, image: np.ndarray, stamp: Any = None, frame_id: str = "") -> None:
        """A new frame (from the subscriber's thread): replaces, and counts as dropped, one not yet processed."""
        self._last_frame = image
        self._slot.put((image, stamp, frame_id))
        self.stats.received, self.stats.dropped = self._slot.posted, self._slot.dropped

    def step(self, timeout: float = 0.5) -> Processed | None:
        """Process the newest frame (waiting up to ``timeout`` s for one). None if no frame or no class."""
        item = self._slot.take(timeout)
        if item is None:
            return None
        _, (image, stamp, frame_id) = item
        if not self.detector.classes:
            return None
        with self._model:
            t0 = time.perf_counter()
            dets = self.detector.detect(image, score_threshold=self.score_threshold)
            ms = (time.perf_counter() - t0) * 1000
        self.stats.processed += 1
        self.stats.ms_total += ms
        return Processed(dets, np.asarray(draw_detections(image, dets)), stamp, frame_id, ms)

    def add_class(self, name: str, boxes: list[list[float]], images: list[Any] | None = None,
                  replace: bool = False) -> list[str]:
        """Register ``name`` from boxes on ``images`` (paths or arrays), or with no images, on the last received
        frame (one box = one shot). Saved before returning; on a failed save the class is taken out again."""
        images = self._shot_images(name, boxes, images)
        with self._model:
            add_and_persist(self.detector, self.bank, name, images, boxes, replace)
            self.shot_frames.record(images, boxes)
        return self.detector.classes

    def add_shots(self, name: str, boxes: list[list[float]], images: list[Any] | None = None) -> int:
        """Append shots to class ``name`` (``Detector.add_shots``), from boxes on ``images`` or, with no images, on
        the last received frame; saved before returning (all or nothing). Returns the class's shot count."""
        images = self._shot_images(name, boxes, images)
        with self._model:
            change_and_persist(self.detector, self.bank, lambda: self.detector.add_shots(name, images, boxes))
            self.shot_frames.record(images, boxes)
        return next(e.shots for e in self.detector.class_entries() if e.name == name)

    def add_negatives(self, name: str | None, boxes: list[list[float]], images: list[Any] | None = None) -> int:
        """Negatives for class ``name`` (None: every class; ``Detector.add_negatives``), from boxes on ``images``
        or on the last received frame; saved before returning (all or nothing). Returns the negative count."""
        images = self._shot_images(name or "negatives", boxes, images)
        with self._model:
            return add_negatives_and_persist(self.detector, self.bank, name, images, boxes)

    def calibrate(self, rate: float = CALIBRATION_SHOT_FRAMES_RATE, images: list[Any] | None = None,
                  view: bool = False) -> tuple[dict[str, float | None], int]:
        """Calibrate every class's scores (``Detector.calibrate``) against the frames shots were boxed on in this
        run, their boxed objects left out, plus ``images`` (paths or arrays) and, with ``view``, the last received
        frame: frames that hold none of the classes. Calibrated scores are on from then on; saved before returning
        (all or nothing). Returns (each class's shift, the frames used)."""
        extra = [load_image(im, what=f"calibration image {i}") for i, im in enumerate(images or [])]
        if view:
            if self._last_frame is None:
                raise ValueError("no frame received yet: view=true calibrates on the last received frame")
            extra.append(self._last_frame)
        with self._model:
            return calibrate_and_persist(self.detector, self.bank, self.shot_frames, extra, rate)

    def _shot_images(self, name: str, boxes: list[list[float]], images: list[Any] | None) -> list[np.ndarray]:
        """The decoded image of each box: ``images`` (paths or arrays), or the last received frame for every box."""
        if images is None:
            if self._last_frame is None:
                raise ValueError("no frame received yet: the boxes need a frame (or give image paths)")
            images = [self._last_frame] * len(boxes)
        return [load_image(im, what=f"class {name!r} image {i}") for i, im in enumerate(images)]

    def remove_class(self, name: str) -> list[str]:
        with self._model:
            remove_and_persist(self.detector, self.bank, name)
        return self.detector.classes

    def classes(self) -> list[str]:
        return self.detector.classes

    def diagnostics(self) -> dict[str, Any]:
        return self.stats.as_dict(self.detector.classes)
