"""Live sources (USB cameras, V4L2 devices, network streams): always the newest frame, never a growing queue.

A grabber thread reads the capture as fast as it delivers into a ``FrameSlot``: a frame that arrives while the
detector is still busy replaces the unconsumed one, which is counted as dropped. Latency therefore stays at one
detector pass and memory at one frame, whatever the camera's rate.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Protocol

import cv2
import numpy as np

from ..slot import FrameSlot
from ..images import check_pixels
from .frame import Frame, SourceError


class Capture(Protocol):
    """What a live source reads: OpenCV's VideoCapture, or anything with the same two methods."""

    def read(self) -> tuple[bool, np.ndarray | None]: ...

    def release(self) -> None: ...


class LiveSource:
    """The newest frame of a capture, with dropped frames counted.

    Args:
        capture: ``read() -> (ok, image)`` and ``release()``; ``ok`` False ends the stream.
        name: prefix of the frames' names.
        bgr: the capture delivers BGR (OpenCV) rather than RGB.

    Attributes:
        grabbed: frames read from the capture so far.
        dropped: frames replaced before the consumer took them.
    """

    kind = "live"

    def __init__(self, capture: Capture, name: str = "camera", bgr: bool = True) -> None:
        self._cap = capture
        self.name = name
        self.bgr = bgr
        self.fps = 30.0  # nominal, for an annotated MP4
        self.skipped: list[tuple[str, str]] = []
        self._slot: FrameSlot[tuple[np.ndarray, float]] = FrameSlot()
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __len__(self) -> int:
        return 0  # unknown: a live stream has no length

    @property
    def grabbed(self) -> int:
        return self._slot.posted

    @property
    def dropped(self) -> int:
        return self._slot.dropped

    def _grab(self) -> None:
        try:
            while not self._stop.is_set():
                ok, image = self._cap.read()
                if not ok or image is None:
                    break
                self._slot.put((image, time.time()))
        except BaseException as e:  # a capture that raises ends the stream; the consumer re-raises it
            self._error = e
        finally:
            self._slot.close()

    def __iter__(self) -> Iterator[Frame]:
        if self._thread is None:
            self._thread = threading.Thread(target=self._grab, name=f"airdet-{self.name}-grabber", daemon=True)
            self._thread.start()
        while (item := self._slot.take()) is not None:
            number, (image, t) = item
            index = number - 1
            if self.bgr:
                image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
            yield Frame(index, np.ascontiguousarray(image), f"{self.name}_{index:06d}", timestamp=t)
        if self._error is not None:
            raise SourceError(f"{self.name}: the capture failed ({self._error})") from self._error

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._cap.release()


def open_camera(spec: str | int) -> LiveSource:
    """A camera by index (``0``), device path (``/dev/video0``) or stream URL (``rtsp://...``), through OpenCV.

    Raises:
        SourceError: the camera cannot be opened or gives no first frame.
    """
    target: str | int = int(spec) if str(spec).isdigit() else str(spec)
    cap = cv2.VideoCapture(target)
    if not cap.isOpened():
        cap.release()
        raise SourceError(f"cannot open camera {spec!r} (is it connected, and is it free? try `v4l2-ctl "
                          "--list-devices`)")
    try:  # a stream's declared size, before a frame is decoded
        check_pixels(cap.get(cv2.CAP_PROP_FRAME_WIDTH), cap.get(cv2.CAP_PROP_FRAME_HEIGHT), f"camera {spec!r}")
    except ValueError as e:
        cap.release()
        raise SourceError(str(e)) from e
    name = f"camera{target}" if isinstance(target, int) else "camera"
    live = LiveSource(cap, name=name)
    live.fps = float(cap.get(cv2.CAP_PROP_FPS)) or 30.0
    return live
