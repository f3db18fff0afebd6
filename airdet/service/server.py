"""``airdet serve``: the console service under uvicorn, optionally fed by any ``airdet detect`` source."""
from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

from ..defaults import SCORE_THRESHOLD
from .app import ServiceConfig, create_app
from .auth import allowed_host_names, is_loopback, load_or_create_token
from .state import Console


# Recorded sources (image folders, videos, bags) play at this rate by default, so an operator can follow them; a
# camera posts every frame it delivers (the stream keeps the newest).
PLAYBACK_FPS = 2.0


def feed(console: Console, spec: str, stride: int = 1, topic: str | None = None, max_fps: float | None = None,
         stop: threading.Event | None = None, loop: bool | None = None) -> threading.Thread:
    """A thread that posts the frames of an ``airdet detect`` source to the console's stream, at most ``max_fps``
    (default: a camera's own rate, ``PLAYBACK_FPS`` for a recording), a recording over and over unless ``loop`` is
    False (default: loop recordings); the stream's latest-frame policy drops what the detector cannot keep up with.
    The source is opened here, so a bad one is an error before the server starts."""
    from ..sources import open_source, source_kind

    live = source_kind(spec) == "camera"
    rate = max_fps if max_fps is not None else (None if live else PLAYBACK_FPS)
    again = (not live) if loop is None else loop
    source = open_source(spec, stride=stride, topic=topic)
    stop = stop or threading.Event()

    def run() -> None:
        current = source
        try:
            while not stop.is_set():
                posted = 0
                for frame in current:
                    if stop.is_set():
                        break
                    t0 = time.perf_counter()
                    console.post_frame(frame.image)
                    posted += 1
                    if rate:
                        stop.wait(max(0.0, 1.0 / rate - (time.perf_counter() - t0)))
                current.close()
                if not again or posted == 0:
                    break
                current = open_source(spec, stride=stride, topic=topic)
        finally:
            current.close()

    thread = threading.Thread(target=run, name="airdet-feed", daemon=True)
    thread.start()
    return thread


def serve(detector, bank: str | None, host: str = "127.0.0.1", port: int = 8000, token_file: str | None = None,
          source: str | None = None, topic: str | None = None, stride: int = 1, max_fps: float | None = None,
          score_threshold: float = SCORE_THRESHOLD, loop: bool | None = None, calibrated_scores: bool = False,
          tls: tuple[str, str] | None = None, token_reads: bool = False) -> None:
    """Serve the console (``tls``: a PEM certificate and key, for HTTPS; ``token_reads``: reads need the token on
    loopback too, as they always do beyond it). The token is shown in the page's URL only when it is made; later
    starts name the file that holds it (a terminal's scroll-back is no place for a secret)."""
    import uvicorn

    token_path = Path(token_file) if token_file else Path.home() / ".config" / "airdet" / "console.token"
    token, created = load_or_create_token(token_path)
    loopback = is_loopback(host)
    console = Console(detector, bank, score_threshold=score_threshold)
    if calibrated_scores:
        console.live.set_calibrated_scores(True)
    app = create_app(console, ServiceConfig(token=token, auth_reads=token_reads or not loopback, loopback=loopback,
                                            allowed_hosts=frozenset(allowed_host_names(host)) if loopback else None))
    shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else (f"[{host}]" if ":" in host else host)
    url = f"{'https' if tls else 'http'}://{shown}:{port}/"
    if created:
        print(f"airdet serve: new token written to {token_path} (mode 0600); open {url}?token={token}",
              file=sys.stderr)
    else:
        print(f"airdet console: {url}?token=<the token in {token_path}>", file=sys.stderr)
    print(f"  {len(detector.classes)} classes{f' from {bank}' if bank else ''}; changes are saved "
          f"{f'to {bank}' if bank else 'nowhere (no --bank)'}", file=sys.stderr)
    if not loopback:
        print(f"  WARNING: bound beyond loopback ({host or 'every interface'}): every call needs the token, and "
              "anyone on the network can try it" + ("" if tls else "; without --tls-cert it travels in clear"),
              file=sys.stderr)
    stop = threading.Event()
    if source:
        feed(console, source, stride=stride, topic=topic, max_fps=max_fps, stop=stop, loop=loop)
    try:
        uvicorn.run(app, host=host, port=port, log_level="warning",
                    **({"ssl_certfile": tls[0], "ssl_keyfile": tls[1]} if tls else {}))
    finally:
        stop.set()
        console.close()
