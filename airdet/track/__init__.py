"""Multi-object tracking for ``airdet detect --track``: supervision's ByteTrack, one tracker per class.

Why ByteTrack from ``supervision`` (the optional ``track`` extra, ``supervision>=0.26,<0.31``): it is
Apache-2.0/MIT-clean, pure Python on numpy and scipy, and installs beside ``opencv-python-headless`` and numpy 2.
norfair 2.3 pins ``numpy<2`` (installing it downgraded numpy here and broke OpenCV 5), and the ``trackers``
package that succeeds supervision's tracker requires the GUI ``opencv-python`` wheel, which overwrites the
headless ``cv2`` this package depends on. ByteTrack's two-stage association also fits a few-shot detector:
detections below the reporting threshold (down to half of it) may only extend an existing track, never start one,
so a true object whose score dips for a frame keeps its track (and is reported with its own low score) while a
one-frame flicker starts none (``min_frames`` consecutive frames before a track is reported).

ByteTrack's constants assume a detector whose true positives score 0.5-0.9: tracks start at its activation
threshold + 0.1, its second stage floor is 0.1, and a new track is confirmed only if IoU x score > 0.3 with its
next detection. A few-shot detector's scores sit lower (the shipped model's true positives score ~0.3-0.4), so
raw scores would confirm no track at all. The tracker therefore sees a monotone rescaling of the scores:
[score_threshold / 2, score_threshold) -> [0.1, 0.5), [score_threshold, 1] -> [0.5, 1], with its activation at
0.4 (tracks start at 0.5, i.e. exactly at ``score_threshold``); the reported scores stay the detector's.

Tracking is per class: ByteTrack matches boxes by IoU only, so one tracker for all classes would let a track jump
from "helmet" to "vest" on the same box.
"""
from __future__ import annotations

import warnings

import numpy as np

from ..defaults import SCORE_THRESHOLD
from ..structures import Detections


class Tracker:
    """Links detections across frames and drops unconfirmed ones.

    Args:
        score_threshold: detections at or above it may start a track; from ``low_threshold`` (half of it) up to it
            they may only continue one.
        min_frames: consecutive frames before a track is reported (2 suppresses one-frame flickers).
        lost_frames: frames a lost track is kept for re-association.
        frame_rate: of the stream, scales ``lost_frames`` as ByteTrack does.

    Raises:
        ImportError: supervision is not installed (``pip install 'airdet[track]'``).
    """

    def __init__(self, score_threshold: float = SCORE_THRESHOLD, min_frames: int = 2, lost_frames: int = 30,
                 frame_rate: float = 30.0) -> None:
        try:
            import supervision  # noqa: F401
        except ImportError as e:
            raise ImportError("tracking needs supervision: pip install 'airdet[track]'") from e
        self.score_threshold = float(score_threshold)
        if not 0.0 < self.score_threshold < 1.0:
            raise ValueError(f"tracking needs a score threshold strictly between 0 and 1, got {score_threshold}")
        self.low_threshold = self.score_threshold / 2
        self.min_frames = min_frames
        self.params = dict(track_activation_threshold=0.4, lost_track_buffer=lost_frames,
                           minimum_matching_threshold=0.8, frame_rate=frame_rate,
                           minimum_consecutive_frames=min_frames)
        self._trackers: dict[str, object] = {}
        self._ids: dict[tuple[str, int], int] = {}  # (class, ByteTrack's id) -> id unique over all classes

    def _tracker(self, name: str):
        if name not in self._trackers:
            import supervision as sv

            with warnings.catch_warnings():  # deprecated in 0.28 in favour of a package we cannot install
                warnings.simplefilter("ignore", FutureWarning)
                self._trackers[name] = sv.ByteTrack(**self.params)
        return self._trackers[name]

    def rescale(self, scores: np.ndarray) -> np.ndarray:
        """Detector scores -> the scale ByteTrack's constants expect (see the module docstring)."""
        t, lo = self.score_threshold, self.low_threshold
        s = np.asarray(scores, np.float64)
        return np.where(s >= t, 0.5 + 0.5 * (s - t) / (1 - t), 0.1 + 0.4 * (s - lo) / (t - lo)).astype(np.float32)

    def update(self, dets: Detections) -> tuple[Detections, np.ndarray]:
        """One frame's detections (pass them down to ``low_threshold``) -> (the tracked ones, [D] int64 track ids).

        Every class seen so far is updated every frame, also with no detection, so that its lost tracks age.
        """
        import supervision as sv

        names = list(dets.class_names)
        for n in names:
            self._tracker(n)
        keep_boxes, keep_scores, keep_labels, keep_ids = [], [], [], []
        for name, tracker in self._trackers.items():
            label = names.index(name) if name in names else -1
            mask = (dets.labels == label) & (dets.scores >= self.low_threshold)
            sv_dets = sv.Detections(xyxy=dets.boxes_xyxy[mask].astype(np.float32).reshape(-1, 4),
                                    confidence=self.rescale(dets.scores[mask]),
                                    class_id=np.full(int(mask.sum()), max(label, 0), dtype=int),
                                    data={"score": dets.scores[mask].astype(np.float32)})
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", FutureWarning)
                tracked = tracker.update_with_detections(sv_dets)
            if label < 0 or len(tracked) == 0:
                continue
            for box, score, tid in zip(tracked.xyxy, tracked.data["score"], tracked.tracker_id):
                key = (name, int(tid))
                if key not in self._ids:
                    self._ids[key] = len(self._ids) + 1
                keep_boxes.append(box)
                keep_scores.append(score)
                keep_labels.append(label)
                keep_ids.append(self._ids[key])
        order = np.argsort(-np.asarray(keep_scores, dtype=np.float32), kind="stable")
        out = Detections(np.asarray(keep_boxes, np.float32).reshape(-1, 4)[order],
                         np.asarray(keep_scores, np.float32)[order], np.asarray(keep_labels, np.int64)[order],
                         names)
        return out, np.asarray(keep_ids, np.int64)[order]
