"""The console's state outside the web framework: the detector behind one model thread, the persisted class bank,
and the live stream (latest-frame slot, annotated result, counters)."""
from __future__ import annotations

import io
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable

import numpy as np
from PIL import Image

from ..api import Detector
from ..defaults import SCORE_THRESHOLD
from ..images import IMAGE_FORMATS, load_image
from ..live import LiveDetector
from ..slot import FrameSlot
from ..visualize import draw_detections


class UploadError(ValueError):
    """An upload refused before decoding: too large, too many pixels, or not an image. ``status`` is the HTTP code."""

    def __init__(self, message: str, status: int = 422) -> None:
        super().__init__(message)
        self.status = status


# JPEG's largest side: a frame the stream could not encode is refused at upload, not found later
MAX_SIDE = 65_500
# Requests queued for the model thread at once; beyond it a request is answered 503 at once
MAX_PENDING = 32


def decode_upload(data: bytes, max_bytes: int, max_pixels: int, what: str = "image") -> np.ndarray:
    """JPEG/PNG/... bytes -> [H, W, 3] uint8 RGB, refusing oversize files and pixel bombs from the header."""
    if len(data) > max_bytes:
        raise UploadError(f"{what}: {len(data)} bytes, over the upload limit of {max_bytes}", status=413)
    if not data:
        raise UploadError(f"{what}: empty upload")
    try:
        img = Image.open(io.BytesIO(data), formats=IMAGE_FORMATS)  # not EPS (Ghostscript) or other exotica
        w, h = img.size
    except Image.DecompressionBombError as e:  # over twice Pillow's own pixel limit: refused at open
        raise UploadError(f"{what}: refused as a decompression bomb ({e})", status=413) from e
    except Exception as e:  # Pillow raises several types for undecodable headers
        raise UploadError(f"{what}: not a decodable image ({type(e).__name__})", status=415) from e
    if w * h > max_pixels:
        raise UploadError(f"{what}: {w}x{h} pixels, over the limit of {max_pixels} (decompression bomb?)", status=413)
    if max(w, h) > MAX_SIDE or min(w, h) < 1:
        raise UploadError(f"{what}: {w}x{h} pixels; each side must be 1 to {MAX_SIDE} (the stream's JPEG limit)")
    try:
        img.load()
    except Exception as e:
        raise UploadError(f"{what}: the image data is damaged ({type(e).__name__}: {e})", status=415) from e
    return load_image(img, what)


def encode_jpeg(rgb: np.ndarray, quality: int = 85) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


class Console:
    """Everything the endpoints act on: the live detector (``live``: the class verbs, persisted all or nothing) and
    the stream. Model work (detect, the class verbs) runs in order on one thread, so the event loop never blocks on
    it and the model is never used by two threads at once.

    Args:
        detector: the detector (its bank is loaded from ``bank_path`` if that file exists).
        bank_path: where the class bank is persisted after every change (None: not persisted).
        score_threshold: default threshold of ``/detect`` and the stream.
    """

    def __init__(self, detector: Detector, bank_path: str | Path | None = None, score_threshold: float = SCORE_THRESHOLD) -> None:
        self.detector = detector
        self.bank_path = Path(bank_path) if bank_path else None
        self.live = LiveDetector(detector, self.bank_path)
        self.score_threshold = score_threshold
        self.model_thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="airdet-model")
        self.lock = threading.Lock()  # the counters and the latest result
        self._pending = 0  # model-thread work queued or running
        self.started = time.time()
        self.detect_calls = 0
        self.detect_ms_total = 0.0
        # stream: frames posted go to one slot; the stream thread takes the newest
        self._slot: FrameSlot[np.ndarray] = FrameSlot()
        self.frames_done = 0
        self.frames_failed = 0
        self.last_error: str | None = None
        self.latest: dict[str, Any] = {"seq": 0, "jpeg": None, "raw_jpeg": None, "detections": [], "ms": 0.0}
        self.latest_image: np.ndarray | None = None  # the stream's last processed frame, for calibrate(view=True)
        self._stop = threading.Event()
        self._stream_thread = threading.Thread(target=self._stream_loop, name="airdet-stream", daemon=True)
        self._stream_thread.start()

    # -- model work, in order on the model thread ------------------------------------------------------------------
    def submit(self, fn: Callable, *args: Any, **kwargs: Any) -> Future:
        """Queue ``fn`` on the model thread; UploadError (503) when ``MAX_PENDING`` are already waiting (each holds a
        decoded frame: an unbounded queue is unbounded memory)."""
        with self.lock:
            if self._pending >= MAX_PENDING:
                raise UploadError(f"{self._pending} requests are waiting for the model; try again shortly", 503)
            self._pending += 1
        future = self.model_thread.submit(fn, *args, **kwargs)
        future.add_done_callback(self._done)
        return future

    def _done(self, _: Future) -> None:
        with self.lock:
            self._pending -= 1

    def detect(self, image: np.ndarray, score_threshold: float | None = None) -> tuple[Any, float]:
        t0 = time.perf_counter()
        dets = self.live.detect(image, self.score_threshold if score_threshold is None else score_threshold)
        ms = (time.perf_counter() - t0) * 1000
        with self.lock:
            self.detect_calls += 1
            self.detect_ms_total += ms
        return dets, ms

    def view(self) -> list[np.ndarray]:
        """The stream's last frame, as one holding none of the classes (``POST /calibrate {"view": true}``)."""
        with self.lock:
            frame = self.latest_image
        if frame is None:
            raise ValueError("view: the stream has no frame yet (POST /frames or start with --source)")
        return [frame]

    # -- the stream ------------------------------------------------------------------------------------------------
    def post_frame(self, image: np.ndarray) -> int:
        """Put a frame in the slot (replacing, and counting as dropped, one not yet processed). Returns its number."""
        return self._slot.put(image)

    @property
    def frames_posted(self) -> int:
        return self._slot.posted

    @property
    def frames_dropped(self) -> int:
        return self._slot.dropped

    def stream_status(self) -> dict[str, Any]:
        """Is the stream thread alive, and how many frames failed (a failed frame costs that frame only)."""
        with self.lock:
            return {"running": self._stream_thread.is_alive() or self._stop.is_set(),
                    "frames_failed": self.frames_failed, "last_error": self.last_error}

    def _stream_loop(self) -> None:
        while not self._stop.is_set():
            item = self._slot.take()
            if item is None:
                return
            seq, image = item
            try:
                self._stream_frame(seq, image)
            except Exception as e:  # a frame, or drawing it, failed: that frame only; the stream goes on
                with self.lock:
                    self.frames_failed += 1
                    self.last_error = f"frame {seq}: {type(e).__name__}: {e}"[:300]

    def _stream_frame(self, seq: int, image: np.ndarray) -> None:
        if not self.detector.classes:
            dets, ms = None, 0.0
        else:
            dets, ms = self.submit(self.detect, image).result()
        jpeg = encode_jpeg(image if dets is None else np.asarray(draw_detections(image, dets)))
        raw = encode_jpeg(image, 92)
        with self.lock:
            self.frames_done += 1
            self.latest = {"seq": seq, "jpeg": jpeg, "raw_jpeg": raw,
                           "detections": [] if dets is None else dets.to_json(), "ms": round(ms, 1)}
            self.latest_image = image

    def metrics(self) -> dict[str, Any]:
        with self.lock:
            return {"uptime_s": round(time.time() - self.started, 1), "classes": len(self.detector.classes),
                    "detect_calls": self.detect_calls,
                    "detect_ms_mean": round(self.detect_ms_total / self.detect_calls, 2) if self.detect_calls else 0.0,
                    "frames_posted": self.frames_posted, "frames_done": self.frames_done,
                    "frames_dropped": self.frames_dropped}

    def close(self) -> None:
        self._stop.set()
        self._slot.close()
        self._stream_thread.join(timeout=2)
        self.model_thread.shutdown(wait=True)
