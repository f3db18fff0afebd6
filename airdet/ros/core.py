"""The ROS node's core without ROS: frames in (newest wins), detections out, and the live detector (``live``: the
class verbs, the bank saved all or nothing after every change) with the frames its boxes lie on: the last received
frame or images. The rospy wrapper (``node.py``) and any rclpy node only translate messages to these calls.

Mapping to ROS 2 (rclpy): subscribe the image topic with a QoS depth of 1 and call ``submit``; run ``step`` in a
timer or a thread and publish what it returns; the add / remove / calibrate commands map to the same JSON topics
(or to services) calling ``live.add_class(name, shot_images(...), boxes)`` and the other verbs.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..api import Detector
from ..defaults import SCORE_THRESHOLD
from ..images import load_image
from ..live import LiveDetector
from ..slot import FrameSlot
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
    failed: int = 0  # frames whose detection raised: each costs that frame, the node goes on
    last_error: str | None = None
    ms_total: float = 0.0
    started: float = field(default_factory=time.time)

    def as_dict(self, classes: list[str]) -> dict[str, Any]:
        return {"received": self.received, "processed": self.processed, "dropped": self.dropped,
                "failed": self.failed, "last_error": self.last_error,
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
        self.live = LiveDetector(detector, self.bank, calibrated_scores=calibrated_scores)
        self.score_threshold = score_threshold
        self.stats = Stats()
        self._slot: FrameSlot[tuple[np.ndarray, Any, str]] = FrameSlot()
        self._last_frame: np.ndarray | None = None

    def submit(self, image: np.ndarray, stamp: Any = None, frame_id: str = "") -> None:
        """A new frame (from the subscriber's thread): replaces, and counts as dropped, one not yet processed."""
        self._last_frame = image
        self._slot.put((image, stamp, frame_id))
        self.stats.received, self.stats.dropped = self._slot.posted, self._slot.dropped

    def step(self, timeout: float = 0.5) -> Processed | None:
        """Process the newest frame (waiting up to ``timeout`` s for one). None if no frame, no class, or the frame
        failed: a frame the engine cannot take (too small for its anchors, say) or a class removed meanwhile costs
        that frame only, counted in ``stats.failed`` with its error, and the node goes on."""
        item = self._slot.take(timeout)
        if item is None:
            return None
        _, (image, stamp, frame_id) = item
        if not self.detector.classes:
            return None
        t0 = time.perf_counter()
        try:
            dets = self.live.detect(image, self.score_threshold)
            annotated = np.asarray(draw_detections(image, dets))
        except Exception as e:  # noqa: BLE001: whatever one frame raises, the node serves the next
            self.stats.failed += 1
            self.stats.last_error = f"frame {stamp}: {type(e).__name__}: {e}"[:300]
            return None
        ms = (time.perf_counter() - t0) * 1000
        self.stats.processed += 1
        self.stats.ms_total += ms
        return Processed(dets, annotated, stamp, frame_id, ms)

    def shot_images(self, name: str | None, boxes: list[list[float]], images: list[Any] | None = None
                    ) -> list[np.ndarray]:
        """The decoded image of each box: ``images`` (paths or arrays), or the last received frame for every box."""
        if images is None:
            if self._last_frame is None:
                raise ValueError("no frame received yet: the boxes need a frame (or give image paths)")
            images = [self._last_frame] * len(boxes)
        return [load_image(im, what=f"class {name or 'negatives'!r} image {i}") for i, im in enumerate(images)]

    def background(self, images: list[Any] | None = None, view: bool = False) -> list[np.ndarray]:
        """Frames that hold none of the classes, for ``live.calibrate``: ``images`` (paths or arrays) and, with
        ``view``, the last received frame."""
        frames = [load_image(im, what=f"calibration image {i}") for i, im in enumerate(images or [])]
        if view:
            if self._last_frame is None:
                raise ValueError("no frame received yet: view=true calibrates on the last received frame")
            frames.append(self._last_frame)
        return frames

    def classes(self) -> list[str]:
        return self.detector.classes

    def diagnostics(self) -> dict[str, Any]:
        return self.stats.as_dict(self.detector.classes)
