"""ROS bags (ROS1 ``.bag``; ROS2 folders with ``.db3`` or ``.mcap`` storage) read with ``rosbags``: no ROS install.

Image topics carry ``sensor_msgs/Image`` (encodings in ``ENCODINGS``) or ``sensor_msgs/CompressedImage`` (JPEG,
PNG: whatever OpenCV decodes). 16-bit images are scaled to 8 bits over their full range, as ``airdet.images`` does
for 16-bit files, so a bag frame and the same image saved as a PNG give the same detections.
"""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..images import check_encoded, check_pixels, load_image
from .frame import Frame, SourceError

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
IMAGE_TYPES = (IMAGE, COMPRESSED)
# encoding -> (channels, numpy dtype, channel order to take for RGB: None = gray)
ENCODINGS: dict[str, tuple[int, str, tuple[int, ...] | None]] = {
    "rgb8": (3, "u1", (0, 1, 2)), "bgr8": (3, "u1", (2, 1, 0)),
    "rgba8": (4, "u1", (0, 1, 2)), "bgra8": (4, "u1", (2, 1, 0)),
    "mono8": (1, "u1", None), "8UC1": (1, "u1", None), "8UC3": (3, "u1", (2, 1, 0)),  # OpenCV order
    "mono16": (1, "u2", None), "16UC1": (1, "u2", None),
    "rgb16": (3, "u2", (0, 1, 2)), "bgr16": (3, "u2", (2, 1, 0)),
}


def bag_path(path: str | Path) -> Path:
    """The path rosbags opens: a ROS1 file, or a ROS2 bag's folder (given the folder or a file inside it)."""
    path = Path(path)
    if path.is_file() and path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return path.parent
    return path


def is_bag(path: str | Path) -> bool:
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.suffix in (".bag", ".db3", ".mcap")


def _open_reader(path: Path) -> Any:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if not path.exists():
        raise SourceError(f"no such ROS bag: {path}")
    reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
    try:
        reader.open()
    except Exception as e:  # rosbags raises its own error types per format; all mean "not a readable bag"
        raise SourceError(f"cannot read {path} as a ROS bag ({type(e).__name__}: {e})") from e
    return reader


def image_topics(path: str | Path) -> list[tuple[str, str, int]]:
    """(topic, message type, message count) of every image topic in a bag, sorted by topic."""
    reader = _open_reader(bag_path(path))
    try:
        found: dict[tuple[str, str], int] = {}
        for c in reader.connections:
            if c.msgtype in IMAGE_TYPES:
                found[(c.topic, c.msgtype)] = found.get((c.topic, c.msgtype), 0) + c.msgcount
        return sorted((t, m, n) for (t, m), n in found.items())
    finally:
        reader.close()


def decode_image(msg: Any, msgtype: str, what: str = "image message") -> np.ndarray:
    """A ``sensor_msgs/Image`` or ``CompressedImage`` message -> [H, W, 3] uint8 RGB.

    Raises:
        SourceError: an encoding outside ``ENCODINGS`` (fatal: every message of a topic has the same one).
        ValueError: a message whose data does not match its header, or compressed data that does not decode.
    """
    raw = msg.data
    # rosbags gives numpy arrays, rospy gives bytes
    data = np.frombuffer(raw, np.uint8) if isinstance(raw, (bytes, bytearray, memoryview)) else np.asarray(raw, np.uint8)
    if msgtype == COMPRESSED:
        check_encoded(data, f"{what} ({msg.format!r})")  # the size from the header, before OpenCV allocates it
        decoded = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        if decoded is None:
            raise ValueError(f"{what}: compressed data ({msg.format!r}) does not decode")
        if decoded.ndim == 3:
            decoded = cv2.cvtColor(decoded, cv2.COLOR_BGRA2RGBA if decoded.shape[2] == 4 else cv2.COLOR_BGR2RGB)
        return load_image(decoded, what)
    enc = msg.encoding
    if enc not in ENCODINGS:
        raise SourceError(f"{what}: unsupported image encoding {enc!r} (supported: {', '.join(ENCODINGS)})")
    channels, dtype, order = ENCODINGS[enc]
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    check_pixels(w, h, what)
    row = w * channels * dt.itemsize
    if h < 1 or w < 1 or step < row or data.size < h * step:
        raise ValueError(f"{what}: {data.size} bytes do not hold a {w}x{h} {enc} image with step {step}")
    pixels = data[: h * step].reshape(h, step)[:, :row].copy().view(dt).reshape(h, w, channels)
    pixels = pixels.astype(pixels.dtype.newbyteorder("="))
    rgb = pixels[:, :, 0] if order is None else pixels[:, :, list(order)]
    return load_image(rgb, what)


class BagSource:
    """Every ``stride``-th image message of one topic, in bag time order.

    Raises:
        SourceError: an unreadable bag, a missing topic (the message lists the image topics there are) or a topic
            that does not carry images.
    """

    kind = "bag"

    def __init__(self, path: str | Path, topic: str, stride: int = 1) -> None:
        if stride < 1:
            raise SourceError(f"--stride must be at least 1, got {stride}")
        self.path = bag_path(path)
        self.topic, self.stride = topic, stride
        self._reader = _open_reader(self.path)
        self._conns = [c for c in self._reader.connections if c.topic == topic]
        if not self._conns:
            topics = [t for t, _, _ in image_topics(self.path)]
            self._reader.close()
            raise SourceError(f"{self.path} has no topic {topic!r}; its image topics: {topics or 'none'}")
        self.msgtype = self._conns[0].msgtype
        if self.msgtype not in IMAGE_TYPES:
            self._reader.close()
            raise SourceError(f"topic {topic!r} carries {self.msgtype}, not {IMAGE} or {COMPRESSED}")
        self.is_ros2 = bool(self._reader.is2)
        self.message_count = sum(c.msgcount for c in self._conns)
        span = (self._reader.end_time - self._reader.start_time) * 1e-9
        # the rate of the annotated MP4: the topic's mean rate over the bag, after the stride
        self.fps = (self.message_count - 1) / span / stride if span > 0 and self.message_count > 1 else 10.0
        self.skipped: list[tuple[str, str]] = []

    def __len__(self) -> int:
        return (self.message_count + self.stride - 1) // self.stride

    def __iter__(self) -> Iterator[Frame]:
        for i, (conn, bag_ns, raw) in enumerate(self._reader.messages(connections=self._conns)):
            if i % self.stride:
                continue
            name = f"frame_{i:06d}"
            try:
                msg = self._reader.deserialize(raw, conn.msgtype)
                image = decode_image(msg, conn.msgtype, f"{self.topic} message {i}")
            except SourceError:
                raise
            except Exception as e:  # a damaged message is skipped and named, the run goes on
                self.skipped.append((f"{self.topic}#{i}", str(e)))
                continue
            stamp = (int(msg.header.stamp.sec), int(msg.header.stamp.nanosec))
            t = stamp[0] + stamp[1] * 1e-9 if stamp != (0, 0) else bag_ns * 1e-9
            yield Frame(i, image, name, timestamp=t, bag_time_ns=int(bag_ns), frame_id=str(msg.header.frame_id),
                        stamp=stamp)

    def close(self) -> None:
        self._reader.close()
