"""Multi-object tracking for ``airdet detect --track``: supervision's ByteTrack, one tracker per class.

Why ByteTrack from ``supervision`` (the optional ``track`` extra, ``supervision>=0.26,<0.31``): it is
Apache-2.0/MIT-clean, pure Python on numpy and scipy, and installs beside ``opencv-python-headless`` and numpy 2.
norfair 2.3 pins ``numpy<2`` (installing it downgraded numpy here and broke OpenCV 5), and the ``trackers``
package that succeeds supervision's tracker requires the GUI ``opencv-python`` wheel, which overwrites the
headless ``cv2`` this package depends on. ByteTrack's two-stage association also fits a few-shot detector:
detections below the reporting threshold (down to ``low_threshold``) may only extend an existing track, never
start one, so a true object whose score dips for a frame keeps its track while a one-frame flicker starts none
(``min_frames`` consecutive frames before a track is reported).

Tracking is per class: ByteTrack matches boxes by IoU only, so one tracker for all classes would let a track jump
from "helmet" to "vest" on the same box.
"""
from __future__ import annotations

import warnings

import numpy as np

from ..structures import Detections


class Tracker:
    """Links detections across frames and drops unconfirmed ones.

    Args:
        score_threshold: detections at or above it may start a track (ByteTrack's activation threshold).
        low_threshold: detections from here to ``score_threshold`` may only continue a track.
        min_frames: consecutive frames before a track is reported (2 suppresses one-frame flickers).
        lost_frames: frames a lost track is kept for re-association.
        frame_rate: of the stream, scales ``lost_frames`` as ByteTrack does.

    Raises:
        ImportError: supervision is not installed (``pip install 'airdet[track]'``).
    """

    def __init__(self, score_threshold: float = 0.3, low_threshold: float = 0.1, min_frames: int = 2,
                 lost_frames: int = 30, frame_rate: float = 30.0) -> None:
        try:
            import supervision  # noqa: F401
        except ImportError as e:
            raise ImportError("tracking needs supervision: pip install 'airdet[track]'") from e
        self.score_threshold = float(score_threshold)
        self.low_threshold = min(float(low_threshold), self.score_threshold)
        self.params = dict(track_activation_threshold=self.score_threshold, lost_track_buffer=lost_frames,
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

    def update(self, dets: Detections) -> tuple[Detections, np.ndarray]:
        """One frame's detections (down to ``low_threshold``) -> (the tracked ones, [D] int64 track ids).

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
                                    confidence=dets.scores[mask].astype(np.float32),
                                    class_id=np.full(int(mask.sum()), max(label, 0), dtype=int))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", FutureWarning)
                tracked = tracker.update_with_detections(sv_dets)
            if label < 0 or len(tracked) == 0:
                continue
            for box, score, tid in zip(tracked.xyxy, tracked.confidence, tracked.tracker_id):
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
