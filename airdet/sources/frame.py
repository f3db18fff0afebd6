"""What every source yields: one RGB frame with where and when it came from."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class SourceError(ValueError):
    """A source that cannot be opened or read: a missing path, an unknown topic or encoding, a dead camera."""


@dataclass
class Frame:
    """One frame of a source.

    Attributes:
        index: position in the source's own sequence (0-based; with a stride or drops, not every index occurs).
        image: [H, W, 3] uint8 RGB.
        name: what the frame is called in outputs: an image path relative to the source, or ``frame_000042``.
        timestamp: seconds: the ROS header stamp (bags), the position in the video, the wall clock (cameras);
            None for still images.
        bag_time_ns: the bag's receive time of the message (bags only), where a detection message is written.
        frame_id: the ROS header frame_id (bags only), copied into the detection message.
    """

    index: int
    image: np.ndarray
    name: str
    timestamp: float | None = None
    bag_time_ns: int | None = None
    frame_id: str = ""
    stamp: tuple[int, int] | None = None  # ROS header stamp (sec, nanosec), copied into detection messages
