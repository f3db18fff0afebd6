"""Several cameras behind one live detector, without ROS: the newest frame of each camera (a frame not taken before
the next one arrives is dropped and counted), the frames waiting from every camera detected in one engine call, and
the recent frames of each camera by stamp, which an operator's boxes lie on. The rclpy node (``airdet.ros2.node``)
translates messages into these calls; the class verbs are the live detector's (``airdet.live``).
"""
from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..live import LiveDetector
from ..structures import Detections
from ..visualize import draw_detections

Stamp = tuple[int, int]  # (seconds, nanoseconds), as a ROS 2 header carries it


@dataclass
class CameraFrame:
    """One camera's processed frame: its detections (and the annotated image, when asked for) with what came with
    the frame, so that the output carries the input's stamp and frame id."""

    camera: str
    detections: Detections
    stamp: Stamp
    frame_id: str
    ms: float
    annotated: np.ndarray | None = None


@dataclass
class CameraStats:
    received: int = 0
    processed: int = 0
    dropped: int = 0
    failed: int = 0
    last_error: str | None = None


@dataclass
class _Waiting:
    image: np.ndarray
    stamp: Stamp
    frame_id: str


@dataclass
class CameraHub:
    """The cameras of one node.

    Args:
        live: the live detector every camera's frames go through.
        cameras: the cameras' names (the image topics).
        score_threshold: reported detections score at least this.
        annotate: also draw each processed frame's detections.
        recent: frames kept per camera for commands that box a region of a recent frame (by stamp).
        batch: detect the waiting frames of every camera in one engine call; False: one camera's frame per call,
            the cameras in turn (what ``benchmarks/ros2_throughput.py --one-at-a-time`` compares against).
    """

    live: LiveDetector
    cameras: list[str]
    score_threshold: float = 0.3
    annotate: bool = False
    recent: int = 16
    batch: bool = True
    stats: dict[str, CameraStats] = field(init=False)

    def __post_init__(self) -> None:
        if not self.cameras or len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"cameras: give one or more distinct names, got {self.cameras!r}")
        self.stats = {c: CameraStats() for c in self.cameras}
        self._cond = threading.Condition()
        self._waiting: dict[str, _Waiting] = {}
        self._recent: dict[str, OrderedDict[Stamp, np.ndarray]] = {c: OrderedDict() for c in self.cameras}
        self._closed = False

    def submit(self, camera: str, image: np.ndarray, stamp: Stamp, frame_id: str = "") -> None:
        """A camera's new frame (from its subscriber's thread): replaces, and counts as dropped, one of that camera
        not yet processed."""
        if camera not in self.stats:
            raise KeyError(f"unknown camera {camera!r}; cameras: {self.cameras}")
        with self._cond:
            s = self.stats[camera]
            s.received += 1
            if camera in self._waiting:
                s.dropped += 1
            self._waiting[camera] = _Waiting(image, stamp, frame_id)
            kept = self._recent[camera]
            kept[stamp] = image
            kept.move_to_end(stamp)
            while len(kept) > self.recent:
                kept.popitem(last=False)
            self._cond.notify()

    def step(self, timeout: float = 0.5) -> list[CameraFrame]:
        """Detect the newest frame of every camera that has one, in one engine call (with ``batch`` off, of the one
        camera whose frame waited longest), waiting up to ``timeout`` s for a first frame. Empty when no frame came, no class is registered, or the batch failed (each camera's
        frame then counts as failed, with the error; the node goes on)."""
        with self._cond:
            if not self._waiting and not self._closed:
                self._cond.wait(timeout)
            if self.batch or not self._waiting:
                batch, self._waiting = self._waiting, {}
            else:  # the camera whose frame has waited longest goes first (insertion order), the others wait on
                first = next(iter(self._waiting))
                batch = {first: self._waiting.pop(first)}
        if not batch or not self.live.classes:
            return []
        names = list(batch)
        t0 = time.perf_counter()
        try:
            with self.live.lock:
                found = self.live.detector.detect_batch([batch[c].image for c in names], self.score_threshold)
            drawn = [np.asarray(draw_detections(batch[c].image, d)) if self.annotate else None
                     for c, d in zip(names, found)]
        except Exception as e:  # noqa: BLE001: whatever one batch raises, the node serves the next frames
            for c in names:
                self.stats[c].failed += 1
                self.stats[c].last_error = f"{type(e).__name__}: {e}"[:300]
            return []
        ms = (time.perf_counter() - t0) * 1000 / len(names)
        out = []
        for c, d, a in zip(names, found, drawn):
            self.stats[c].processed += 1
            out.append(CameraFrame(c, d, batch[c].stamp, batch[c].frame_id, ms, a))
        return out

    def frame(self, camera: str | None = None, stamp: Stamp | None = None) -> np.ndarray:
        """The frame an operator's boxes lie on: ``camera``'s (default: the first camera) at ``stamp`` (default: its
        newest). ValueError naming what is missing."""
        camera = camera or self.cameras[0]
        if camera not in self._recent:
            raise ValueError(f"unknown camera {camera!r}; cameras: {self.cameras}")
        with self._cond:
            kept = self._recent[camera]
            if not kept:
                raise ValueError(f"no frame received yet from {camera}: the boxes need a frame")
            if stamp is None:
                return next(reversed(kept.values()))
            if stamp not in kept:
                raise ValueError(f"no frame of {camera} at stamp {stamp[0]}.{stamp[1]:09d} among its last "
                                 f"{len(kept)} (from {next(iter(kept))[0]} to {next(reversed(kept))[0]} s)")
            return kept[stamp]

    def diagnostics(self) -> dict[str, Any]:
        return {"classes": self.live.classes, "cameras": {c: vars(s) for c, s in self.stats.items()}}

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
