"""What the detection loop hands every sink: a frame, its detections and (with tracking) their track ids."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..sources.frame import Frame
from ..structures import Detections


@dataclass
class FrameResult:
    """One processed frame.

    Attributes:
        frame: the source frame.
        detections: boxes XYXY in the frame's pixels, scores, labels into ``detections.class_names``.
        track_ids: [D] int64 track ids with ``--track``, else None.
        ms: detector time for this frame, milliseconds.
    """

    frame: Frame
    detections: Detections
    track_ids: np.ndarray | None = None
    ms: float = 0.0

    def record(self) -> dict[str, Any]:
        """The frame's JSONL line (JSON-ready)."""
        d = self.detections
        rec: dict[str, Any] = {
            "index": self.frame.index, "name": self.frame.name, "timestamp": self.frame.timestamp,
            "height": int(self.frame.image.shape[0]), "width": int(self.frame.image.shape[1]),
            "detections": d.to_json(self.track_ids), "ms": round(self.ms, 2)}
        if self.frame.bag_time_ns is not None:
            rec["bag_time_ns"] = self.frame.bag_time_ns
        return rec


class Sink:
    """An output of the detection loop: ``write`` once per frame, ``close`` once at the end (also after Ctrl-C or
    an error, so what was processed is kept)."""

    def write(self, result: FrameResult) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass
