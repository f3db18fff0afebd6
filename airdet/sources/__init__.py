"""Frame sources for ``airdet detect``, the console and the ROS node: images, folders, globs, videos, cameras and
ROS bags, each an iterable of :class:`Frame` with a ``close()``, opened from one string by :func:`open_source`.

Built on ``airdet.images`` only; nothing below this package imports it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Protocol

from .files import IMAGE_EXTENSIONS, ImageFiles
from .frame import Frame, SourceError
from .live import LiveSource, open_camera
from .rosbag import BagSource, image_topics, is_bag
from .video import VIDEO_EXTENSIONS, VideoFile


class Source(Protocol):
    kind: str
    skipped: list[tuple[str, str]]

    def __iter__(self): ...

    def __len__(self) -> int: ...

    def close(self) -> None: ...


def source_kind(spec: str) -> str:
    """``camera``, ``bag``, ``video`` or ``images``, from the string alone (and what is at that path)."""
    s = str(spec)
    if s.isdigit() or s.startswith("/dev/video") or s.split("://", 1)[0] in ("rtsp", "rtmp", "http", "https"):
        return "camera"
    path = Path(s)
    if is_bag(path):
        return "bag"
    if path.suffix.lower() in VIDEO_EXTENSIONS:
        return "video"
    return "images"


def open_source(spec: str, stride: int = 1, topic: str | None = None) -> Source:
    """Open a source from its command-line spelling.

    Args:
        spec: an image, folder or glob; a video file; a camera index, ``/dev/videoN`` or stream URL; a ROS1 ``.bag``
            or a ROS2 bag folder (or its ``.db3`` / ``.mcap`` file).
        stride: take every N-th frame (videos and bags).
        topic: the image topic of a bag (required for bags; :func:`image_topics` lists them).

    Raises:
        SourceError: the source does not exist or cannot be opened (the message says why).
    """
    kind = source_kind(spec)
    if kind == "camera":
        return open_camera(spec)
    if kind == "bag":
        if not topic:
            raise SourceError(f"{spec} is a ROS bag: give --topic (image topics: "
                              f"{[t for t, _, _ in image_topics(spec)]})")
        return BagSource(spec, topic, stride)
    if kind == "video":
        return VideoFile(spec, stride)
    return ImageFiles(spec)


__all__ = ["Frame", "SourceError", "Source", "ImageFiles", "VideoFile", "LiveSource", "BagSource", "open_source",
           "open_camera", "image_topics", "source_kind", "IMAGE_EXTENSIONS", "VIDEO_EXTENSIONS"]
