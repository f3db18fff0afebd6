"""Machine-readable outputs: a JSONL line per frame (crash-safe) and COCO results JSON (written at the end)."""
from __future__ import annotations

import json
import os
from pathlib import Path

from ..images import atomic_write_bytes
from .result import FrameResult, Sink


class JsonlSink(Sink):
    """One JSON line per frame, each line written with a single ``write`` system call and no user-space buffer, so a
    run killed at any moment (``kill -9`` included) leaves every finished frame and no partial line."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o666)

    def write(self, result: FrameResult) -> None:
        data = (json.dumps(result.record(), separators=(",", ":")) + "\n").encode()
        view = memoryview(data)
        while view:  # a regular file takes it in one call; the loop is for the rare short write
            view = view[os.write(self._fd, view):]

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


class CocoResultsSink(Sink):
    """COCO detection results (``[{image_id, category_id, bbox: [x, y, w, h], score}]``), atomically at the end.

    ``image_id`` is the frame's index in its source and ``category_id`` the class's 1-based position in the bank;
    ``categories`` (written beside, ``<stem>.categories.json``) maps them to names, and the frame names to ids.
    """

    def __init__(self, path: str | Path, class_names: list[str]) -> None:
        self.path = Path(path)
        self.class_names = list(class_names)
        self.results: list[dict] = []
        self.images: list[dict] = []

    def write(self, result: FrameResult) -> None:
        f, d = result.frame, result.detections
        self.images.append({"id": f.index, "file_name": f.name, "height": int(f.image.shape[0]),
                            "width": int(f.image.shape[1])})
        for (x1, y1, x2, y2), score, name in zip(d.boxes_xyxy.tolist(), d.scores.tolist(), d.names):
            self.results.append({"image_id": f.index, "category_id": self.class_names.index(name) + 1,
                                 "bbox": [round(x1, 2), round(y1, 2), round(x2 - x1, 2), round(y2 - y1, 2)],
                                 "score": round(score, 5)})

    def close(self) -> None:
        atomic_write_bytes(self.path, json.dumps(self.results).encode())
        cats = {"categories": [{"id": i + 1, "name": n} for i, n in enumerate(self.class_names)],
                "images": self.images}
        atomic_write_bytes(self.path.with_suffix(".categories.json"), json.dumps(cats, indent=1).encode())
