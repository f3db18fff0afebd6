"""``airdet serve``: the operator console."""
from __future__ import annotations

import argparse

from .options import (add_engine_options, add_model_options, add_score_threshold, frame_rate, open_model,
                      port_number, positive_int)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="the operator console: a local service and page to box new classes and watch "
                                     "detections")
    p.add_argument("--bank", help="class bank to load at start and save after every change")
    add_model_options(p)
    p.add_argument("--host", default="127.0.0.1", help="bind address (beyond loopback every call needs the token)")
    p.add_argument("--port", type=port_number, default=8000)
    p.add_argument("--token-file", help="bearer token file (created, mode 0600, if missing; default "
                                        "~/.config/airdet/console.token)")
    p.add_argument("--tls-cert", help="serve HTTPS with this PEM certificate (with --tls-key): beyond loopback the "
                                      "token otherwise travels in clear (docs/console.md)")
    p.add_argument("--tls-key", help="the certificate's PEM private key")
    p.add_argument("--token-reads", action="store_true",
                   help="reads (the camera frame, the bank's crops, the page) need the token on loopback too: other "
                        "local users and processes then see nothing (beyond loopback they always need it)")
    p.add_argument("--source", help="feed the live stream from any airdet detect source (video, camera, bag, ...)")
    p.add_argument("--topic", help="image topic of a bag --source")
    p.add_argument("--stride", type=positive_int, default=1)
    p.add_argument("--max-fps", type=frame_rate, default=None,
                   help="rate at which --source frames are posted (default: a camera's own; 2 for a folder, video "
                        "or bag, so that an operator can follow it)")
    p.add_argument("--no-loop", dest="loop", action="store_false", default=None,
                   help="play a folder, video or bag --source once (default: over and over)")
    add_score_threshold(p, "initial score threshold", old=("--score",))
    p.add_argument("--calibrated-scores", action="store_true",
                   help="report calibrated scores from the start (the bank's calibrations; the page's Calibrate "
                        "makes new ones)")
    add_engine_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        import fastapi  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError as e:
        raise ImportError("the console needs FastAPI and uvicorn: pip install 'airdet[serve]'") from e
    from ..service.server import serve

    if bool(args.tls_cert) != bool(args.tls_key):
        raise ValueError("give --tls-cert and --tls-key together (a PEM certificate and its private key)")
    for f in (args.tls_cert, args.tls_key):
        if f and not __import__("pathlib").Path(f).is_file():
            raise ValueError(f"no such file: {f}")
    check_bind(args.host, args.port)  # before the model loads: a port in use is one line, not uvicorn's exit 3
    det = open_model(args)
    serve(det, args.bank, host=args.host, port=args.port, token_file=args.token_file, source=args.source,
          topic=args.topic, stride=args.stride, max_fps=args.max_fps, score_threshold=args.score_threshold,
          loop=args.loop, calibrated_scores=args.calibrated_scores, tls=(args.tls_cert, args.tls_key)
          if args.tls_cert else None, token_reads=args.token_reads)
    return 0


def check_bind(host: str, port: int) -> None:
    """Raise ValueError naming the problem if (host, port) cannot be listened on now."""
    import socket

    try:
        infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except OSError as e:
        raise ValueError(f"--host {host!r}: not an address or name this machine can bind ({e})") from None
    family, kind, proto, _, address = infos[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn does
        try:
            s.bind(address)
        except OSError as e:
            raise ValueError(f"cannot listen on {host or '*'}:{port}: {e.strerror or e}") from None
