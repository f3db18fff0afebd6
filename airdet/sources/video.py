"""Video files read with OpenCV (MP4, AVI, MKV, MOV, WebM: whatever its FFmpeg build decodes)."""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2

from ..images import check_pixels
from .frame import Frame, SourceError

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v", ".mpg", ".mpeg")


class VideoFile:
    """Every ``stride``-th frame of a video file, with its position in seconds.

    Raises:
        SourceError: the file is missing or OpenCV cannot open it.
    """

    kind = "video"

    def __init__(self, path: str | Path, stride: int = 1) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise SourceError(f"no such video file: {self.path}")
        if stride < 1:
            raise SourceError(f"--stride must be at least 1, got {stride}")
        self.stride = stride
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise SourceError(f"cannot open {self.path} as a video (OpenCV could not decode it)")
        try:  # the stream's declared size, before a frame is decoded
            check_pixels(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH), self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT),
                         f"video {self.path}")
        except ValueError as e:
            self._cap.release()
            raise SourceError(str(e)) from e
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS)) or 0.0
        count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.frame_count = count if count > 0 else None
        self.skipped: list[tuple[str, str]] = []

    def __len__(self) -> int:
        return 0 if self.frame_count is None else (self.frame_count + self.stride - 1) // self.stride

    def __iter__(self) -> Iterator[Frame]:
        i = 0
        while True:
            if i % self.stride:
                # grab() skips the colour conversion and copy of frames that are not taken
                if not self._cap.grab():
                    break
                i += 1
                continue
            ok, bgr = self._cap.read()
            if not ok:
                break
            t = i / self.fps if self.fps > 0 else self._cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
            yield Frame(i, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), f"frame_{i:06d}", timestamp=t)
            i += 1

    def close(self) -> None:
        self._cap.release()
