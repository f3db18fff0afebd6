"""Annotated outputs people look at: one image per frame, or one MP4 for a stream."""
from __future__ import annotations

import io
import os
import secrets
from pathlib import Path

import cv2
import numpy as np

from ..images import atomic_write_bytes
from ..visualize import draw_detections
from .result import FrameResult, Sink


def annotate(result: FrameResult, score_threshold: float = 0.0) -> np.ndarray:
    """The frame with its detections drawn: [H, W, 3] uint8 RGB."""
    return np.asarray(draw_detections(result.frame.image, result.detections, score_threshold=score_threshold,
                                      track_ids=result.track_ids))


class FramesSink(Sink):
    """Annotated frames as JPEG files under ``folder``, named after the frames (sub-folders of a source kept): a
    frame ``a.jpg`` is written as ``a.jpg``, any other ``a.png`` as ``a.png.jpg`` (so ``a.jpg`` and ``a.png`` of one
    folder do not overwrite each other)."""

    def __init__(self, folder: str | Path, quality: int = 90) -> None:
        self.folder = Path(folder)
        self.quality = quality

    def write(self, result: FrameResult) -> None:
        from PIL import Image

        buf = io.BytesIO()
        image = annotate(result)
        if max(image.shape[:2]) > 65_500:  # over JPEG's largest side: PNG has no such limit
            Image.fromarray(image).save(buf, format="PNG")
            suffix = ".png"
        else:
            Image.fromarray(image).save(buf, format="JPEG", quality=self.quality)
            suffix = ".jpg"
        name = Path(result.frame.name)
        out = name if name.suffix.lower() == suffix else name.with_name(name.name + suffix)
        atomic_write_bytes(self.folder / out, buf.getvalue())


class VideoSink(Sink):
    """An annotated MP4 (``mp4v``) at the source's frame rate; frames of another size are resized to the first's.

    Written under a temporary name and renamed at ``close``, so the path only ever holds a complete file.
    """

    def __init__(self, path: str | Path, fps: float = 30.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # players and OpenCV's MPEG-4 encoder want a plausible rate; a bag's timestamps may give anything
        self.fps = min(max(float(fps), 1.0), 120.0) if fps and fps > 0 else 30.0
        self._tmp = self.path.parent / f".{self.path.stem}.{secrets.token_hex(4)}.tmp{self.path.suffix}"
        self._writer: cv2.VideoWriter | None = None
        self._size: tuple[int, int] | None = None
        self.frames = 0

    def write(self, result: FrameResult) -> None:
        rgb = annotate(result)
        if self._writer is None:
            self._size = (rgb.shape[1], rgb.shape[0])
            writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, self._size)
            if not writer.isOpened():
                writer.release()
                raise RuntimeError(f"OpenCV cannot write an MP4 at {self.path} ({self._size[0]}x{self._size[1]} at "
                                   f"{self.fps:g} FPS)")
            self._writer = writer
        if (rgb.shape[1], rgb.shape[0]) != self._size:
            rgb = cv2.resize(rgb, self._size)
        self._writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
            if self._tmp.exists():
                os.replace(self._tmp, self.path)
