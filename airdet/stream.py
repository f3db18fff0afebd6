"""The detection loop behind ``airdet detect``: a Detector over a frame source into sinks, with a progress bar, an
optional frame-rate cap and tracker, and a summary. Whatever stops it (the end, Ctrl-C, a source error) every
sink is closed, so each output holds every frame processed before the stop."""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from .defaults import SCORE_THRESHOLD
from .sinks import FrameResult, Sink
from .sources import SourceError
from .track import Tracker


@dataclass
class StreamSummary:
    """What one run did. ``detector_ms`` is ``Detector.detect`` alone; ``loop_ms`` adds reading, decoding, the
    tracker and every sink (both means per processed frame)."""

    frames: int = 0
    detections: Counter = field(default_factory=Counter)
    detector_ms: float = 0.0
    loop_ms: float = 0.0
    seconds: float = 0.0
    dropped: int = 0
    skipped: list[tuple[str, str]] = field(default_factory=list)
    interrupted: bool = False
    error: str | None = None
    # with a tracker: detections at or above the score threshold before it, and the frames a track needs
    untracked: int | None = None
    track_min_frames: int = 0

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"frames": self.frames, "detections": dict(self.detections), "detector_ms": round(self.detector_ms, 2),
                "loop_ms": round(self.loop_ms, 2), "fps": round(self.fps, 3), "seconds": round(self.seconds, 3),
                "dropped": self.dropped, "skipped": [list(s) for s in self.skipped],
                "interrupted": self.interrupted, "error": self.error,
                **({} if self.untracked is None else {"detections_before_tracking": self.untracked})}

    def text(self) -> str:
        lines = [f"{self.frames} frames in {self.seconds:.1f} s ({self.fps:.2f} FPS): detector {self.detector_ms:.1f} "
                 f"ms/frame, whole loop {self.loop_ms:.1f} ms/frame"]
        if self.detections:
            lines.append("detections: " + ", ".join(f"{n} {c}" for n, c in sorted(self.detections.items())))
        else:
            lines.append("detections: none")
        if self.untracked is not None and self.untracked > sum(self.detections.values()):
            lines.append(f"tracking: {self.untracked} detections above the threshold, "
                         f"{sum(self.detections.values())} of them in confirmed tracks (a track is reported once "
                         f"its object is found in {self.track_min_frames} consecutive frames; a folder of unrelated "
                         "stills confirms few or none)")
        if self.dropped:
            lines.append(f"dropped {self.dropped} live frames that arrived while the detector was busy")
        if self.skipped:
            lines.append(f"skipped {len(self.skipped)} unreadable input(s):")
            lines += [f"  {what}: {why}" for what, why in self.skipped[:20]]
            if len(self.skipped) > 20:
                lines.append(f"  ... and {len(self.skipped) - 20} more")
        if self.interrupted:
            lines.append("stopped by Ctrl-C; the outputs hold every frame processed before it")
        if self.error:
            lines.append(f"stopped by an error: {self.error}")
        return "\n".join(lines)


def _close_all(things: list[Any]) -> None:
    """Close every source and sink, even when one fails; the first failure is raised after all were tried."""
    first: BaseException | None = None
    for thing in things:
        try:
            thing.close()
        except BaseException as e:
            first = first or e
    if first is not None:
        raise first


def run_stream(detector: Any, source: Any, sinks: list[Sink], score_threshold: float = SCORE_THRESHOLD,
               max_fps: float | None = None, tracker: Tracker | None = None, progress: bool = True,
               max_frames: int | None = None) -> StreamSummary:
    """Detect in every frame of ``source`` and hand each result to every sink.

    Args:
        detector: a ``Detector`` (or anything with its ``detect(image, score_threshold)``).
        source: an iterable of ``Frame`` with ``close()``, ``skipped`` and ``__len__`` (0 = unknown).
        sinks: outputs; all are closed at the end, whatever ends the run.
        score_threshold: reported detections score at least this (with a tracker, lower scores down to its
            ``low_threshold`` reach the tracker, which may only use them to continue a track).
        max_fps: process at most this many frames per second (live sources drop the rest).
        tracker: links detections across frames and reports only confirmed tracks.
        max_frames: stop after this many frames.

    Returns:
        The summary; ``error`` is set when a source error stopped the run (outputs are still complete up to it).
    """
    from tqdm import tqdm

    summary = StreamSummary()
    threshold = score_threshold if tracker is None else min(score_threshold, tracker.low_threshold)
    total = len(source) or None
    if max_frames and total:
        total = min(total, max_frames)
    bar = tqdm(total=total, unit="frame", disable=not progress, dynamic_ncols=True)
    det_ms = loop_ms = 0.0
    start = time.perf_counter()
    last = start
    try:
        for frame in source:
            t0 = time.perf_counter()
            dets = detector.detect(frame.image, score_threshold=threshold)
            t1 = time.perf_counter()
            track_ids = None
            if tracker is not None:
                summary.untracked = (summary.untracked or 0) + int((dets.scores >= score_threshold).sum())
                summary.track_min_frames = tracker.min_frames
                dets, track_ids = tracker.update(dets)
            result = FrameResult(frame, dets, track_ids, ms=(t1 - t0) * 1000)
            for sink in sinks:
                sink.write(result)
            summary.frames += 1
            summary.detections.update(dets.names)
            det_ms += (t1 - t0) * 1000
            now = time.perf_counter()
            loop_ms += (now - last) * 1000
            summary.dropped = getattr(source, "dropped", 0)
            bar.update(1)
            bar.set_postfix(fps=f"{summary.frames / (now - start):.2f}", drops=summary.dropped, refresh=False)
            if max_frames and summary.frames >= max_frames:
                break
            if max_fps:
                wait = 1.0 / max_fps - (time.perf_counter() - t0)
                if wait > 0:
                    time.sleep(wait)
            last = time.perf_counter()
    except KeyboardInterrupt:
        summary.interrupted = True
    except SourceError as e:
        summary.error = str(e)
    except (OSError, RuntimeError) as e:  # an output that cannot be written (disk full, codec missing)
        summary.error = f"{type(e).__name__}: {e}"
    finally:
        bar.close()
        summary.seconds = time.perf_counter() - start
        summary.dropped = getattr(source, "dropped", 0)
        summary.skipped = list(getattr(source, "skipped", []))
        _close_all([source, *sinks])
    if summary.frames:
        summary.detector_ms = det_ms / summary.frames
        summary.loop_ms = loop_ms / summary.frames
    return summary
