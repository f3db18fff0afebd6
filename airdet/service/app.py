"""The console's HTTP API (FastAPI). Every refusal is a 4xx with a JSON ``detail``; model work runs on the
console's model thread, so ``/health`` answers while a ``/detect`` is running.

Auth: every mutating call needs ``Authorization: Bearer <token>``; with ``auth_reads`` (any bind other than
loopback) reads need it too. Browsers cannot put headers on a page load, an ``<img>`` or an ``EventSource``, so
read calls also accept ``?token=`` (``airdet serve`` prints the page's address with it, as Jupyter does).
"""
from __future__ import annotations

import asyncio
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fastapi import Depends, FastAPI, HTTPException, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response, StreamingResponse

from ..classes import ClassBankError
from ..commands import bounded_json, check_rate, strict_bool
from ..classes.contact_sheet import contact_sheet
from ..live import BankSaveError
from ..defaults import CALIBRATION_SHOT_FRAMES_RATE
from ..structures import check_score_threshold
from .auth import host_name, token_matches
from .state import Console, UploadError, decode_upload

STATIC = Path(__file__).parent / "static"
# On every answer. The page loads its script and style from /static only; 'unsafe-inline' styles: the page sets a
# few element styles from its script.
SECURITY_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data: blob:; style-src 'self' 'unsafe-inline'; "
                               "script-src 'self'; connect-src 'self'; object-src 'none'; base-uri 'none'; "
                               "frame-ancestors 'none'; form-action 'self'",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "Cross-Origin-Opener-Policy": "same-origin",
    "Cross-Origin-Resource-Policy": "same-origin",
}
IMAGE_TYPES = ("image/jpeg", "image/png", "image/bmp", "image/webp", "application/octet-stream")


@dataclass
class ServiceConfig:
    """Limits and auth of the service (only the CLI reads user settings; this takes plain values)."""

    token: str
    auth_reads: bool = False  # reads need the token too (beyond loopback always; on loopback with --token-reads)
    loopback: bool = True  # bound to loopback (only the wording of a refusal depends on it)
    allowed_hosts: frozenset[str] | None = None  # Host header names answered (None: any; reads need the token)
    max_upload_bytes: int = 20 * 2**20
    max_pixels: int = 40_000_000
    max_shots: int = 10


def create_app(console: Console, cfg: ServiceConfig) -> FastAPI:
    """The FastAPI app serving ``console``."""
    # no /docs or /redoc: their pages load Swagger UI from a CDN, which an offline robot cannot reach; the schema
    # is at /openapi.json, a read like any other (below: behind the token wherever reads are)
    app = FastAPI(docs_url=None, redoc_url=None, openapi_url=None, title="airdet console", version="1",
                  description="Few-shot detection service: register classes from a few boxes, detect them in "
                              "uploaded or streamed frames.")
    app.state.console, app.state.cfg = console, cfg

    @app.middleware("http")
    async def _security_headers(request: Request, call_next):
        # the page is served by this app alone (no CDN, no inline script): nothing else may run in it, frame it or
        # learn its URL (which may carry ?token=) from a Referer
        response = await call_next(request)
        for name, value in SECURITY_HEADERS.items():
            response.headers.setdefault(name, value)
        return response

    @app.middleware("http")
    async def _host_check(request: Request, call_next):
        # a loopback console answers reads without the token: refuse any Host name it is not bound to, so that a
        # page that rebinds its DNS name to 127.0.0.1 cannot read the camera
        if cfg.allowed_hosts is not None and host_name(request.headers.get("host")) not in cfg.allowed_hosts:
            return JSONResponse({"detail": f"Host {request.headers.get('host')!r} is not a name this console is "
                                           f"bound to ({', '.join(sorted(cfg.allowed_hosts))})"}, status_code=421)
        return await call_next(request)

    def check_write(request: Request) -> None:
        if not token_matches(request.headers.get("authorization"), cfg.token):
            raise HTTPException(401, "this call needs the header 'Authorization: Bearer <token>' (airdet serve "
                                     "prints the token, or see --token-file)")

    def has_token(request: Request) -> bool:
        query = request.query_params.get("token")
        return token_matches(request.headers.get("authorization"), cfg.token) or (
            query is not None and token_matches(f"Bearer {query}", cfg.token))

    def check_read(request: Request) -> None:
        if not cfg.auth_reads or has_token(request):
            return
        why = "reads need the token (--token-reads)" if cfg.loopback else "this service is not bound to loopback"
        raise HTTPException(401, f"{why}: every call needs the token ('Authorization: Bearer <token>' or ?token=)")

    @app.exception_handler(UploadError)
    async def _upload(request: Request, e: UploadError) -> JSONResponse:
        return JSONResponse({"detail": str(e)}, status_code=e.status)

    @app.exception_handler(ClassBankError)
    async def _bank(request: Request, e: ClassBankError) -> JSONResponse:
        return JSONResponse({"detail": str(e)}, status_code=422)

    @app.exception_handler(BankSaveError)
    async def _save(request: Request, e: BankSaveError) -> JSONResponse:
        return JSONResponse({"detail": str(e)}, status_code=507)  # Insufficient Storage: the disk refused

    @app.exception_handler(ValueError)
    async def _value(request: Request, e: ValueError) -> JSONResponse:
        return JSONResponse({"detail": str(e)}, status_code=422)

    @app.exception_handler(KeyError)
    async def _key(request: Request, e: KeyError) -> JSONResponse:
        return JSONResponse({"detail": e.args[0] if e.args else "not found"}, status_code=404)

    async def run(fn, *args, **kwargs) -> Any:
        return await asyncio.wrap_future(console.submit(fn, *args, **kwargs))

    async def read_body(request: Request) -> bytes:
        declared = request.headers.get("content-length")
        if declared and declared.isdigit() and int(declared) > cfg.max_upload_bytes + 64 * 1024:
            raise UploadError(f"request of {declared} bytes, over the upload limit of {cfg.max_upload_bytes}", 413)
        chunks, size = [], 0
        async for chunk in request.stream():
            size += len(chunk)
            if size > cfg.max_upload_bytes + 64 * 1024:
                raise UploadError(f"request over the upload limit of {cfg.max_upload_bytes} bytes", 413)
            chunks.append(chunk)
        return b"".join(chunks)

    def bounded(request: Request, limit: int) -> Request:
        """The request with its body refused past ``limit`` bytes: at once from Content-Length, else while it is
        read, so a multipart upload is never spooled whole before the limit applies."""
        declared = request.headers.get("content-length")
        if declared and declared.isdigit() and int(declared) > limit:
            raise UploadError(f"request of {declared} bytes, over the limit of {limit} for this call", 413)
        received = 0

        async def receive():
            nonlocal received
            message = await request.receive()
            received += len(message.get("body", b""))
            if received > limit:
                raise UploadError(f"request over the limit of {limit} bytes for this call", 413)
            return message
        return Request(request.scope, receive)

    async def image_from_request(request: Request, field: str = "image") -> Any:
        ctype = request.headers.get("content-type", "")
        if ctype.startswith("multipart/form-data"):
            form = await bounded(request, cfg.max_upload_bytes + 64 * 1024).form(max_part_size=cfg.max_upload_bytes + 1)
            upload = form.get(field)
            if upload is None or isinstance(upload, str):
                raise UploadError(f"multipart upload without a file in field {field!r}")
            data = await upload.read()
        elif ctype.split(";")[0].strip() in IMAGE_TYPES:
            data = await read_body(request)
        else:
            raise UploadError(f"send the image as multipart field {field!r} or as a raw body with Content-Type "
                              f"image/jpeg or image/png (got {ctype or 'none'!r})", status=415)
        # decoded on a worker thread: a large JPEG takes the event loop tens of milliseconds, which the stream and
        # every other request would wait for
        return await asyncio.to_thread(decode_upload, data, cfg.max_upload_bytes, cfg.max_pixels, "image")

    async def shots_form(request: Request, route: str, fields: str) -> tuple[Any, list, list]:
        """A multipart form of K shots: (the form, K decoded images, K boxes), every field checked."""
        if not request.headers.get("content-type", "").startswith(("multipart/form-data",
                                                                    "application/x-www-form-urlencoded")):
            raise UploadError(f"{route} takes multipart/form-data: {fields}", 415)
        form = await bounded(request, cfg.max_shots * cfg.max_upload_bytes + 64 * 1024).form(
            max_files=cfg.max_shots, max_part_size=cfg.max_upload_bytes + 1)
        raw = form.get("boxes")
        if not isinstance(raw, str) or not raw:
            raise ValueError("field 'boxes': a JSON list of [x1, y1, x2, y2] boxes, one per image")
        boxes = bounded_json(raw, "field 'boxes'", max_depth=3)
        uploads = [f for f in form.getlist("images") if not isinstance(f, str)]
        if not uploads:
            raise ValueError("field 'images': at least one image file")
        if not isinstance(boxes, list) or len(boxes) != len(uploads):
            raise ValueError(f"field 'boxes': one box per image ({len(uploads)} images)")
        images = [await asyncio.to_thread(decode_upload, await f.read(), cfg.max_upload_bytes, cfg.max_pixels,
                                          f"images[{i}]") for i, f in enumerate(uploads)]
        return form, images, boxes

    def threshold(value: str | None) -> float | None:
        if value is None:
            return None
        try:
            return check_score_threshold(float(value))
        except (TypeError, ValueError):
            raise ValueError(f"score_threshold must be a number in [0, 1], got {value!r}") from None

    @app.get("/health")
    async def health(request: Request) -> dict:
        # open to every caller (a supervisor's probe has no token); where reads need the token, the details too
        stream = console.stream_status()
        status = {"status": "ok" if stream["running"] else "degraded"}
        if cfg.auth_reads and not has_token(request):
            return status
        return {**status, "classes": len(console.detector.classes), "stream": stream}

    @app.get("/openapi.json", dependencies=[Depends(check_read)], include_in_schema=False)
    async def openapi() -> dict:
        return app.openapi()

    @app.get("/metrics", dependencies=[Depends(check_read)])
    async def metrics() -> dict:
        return console.metrics()

    @app.post("/detect", dependencies=[Depends(check_write)])
    async def detect(request: Request, score_threshold: str | None = None) -> dict:
        """Detect every registered class in one image (multipart field ``image`` or a raw JPEG/PNG body)."""
        image = await image_from_request(request)
        t = threshold(score_threshold)
        if not console.detector.classes:
            raise HTTPException(409, "no class registered: POST /classes first")
        dets, ms = await run(console.detect, image, t)
        return {"detections": dets.to_json(), "ms": round(ms, 2), "height": image.shape[0],
                "width": image.shape[1]}

    @app.get("/classes", dependencies=[Depends(check_read)])
    async def list_classes() -> dict:
        entries = console.detector.class_entries()
        return {"classes": [{"name": e.name, "shots": e.shots,
                             "negatives": len(e.negatives) if e.negatives is not None else 0} for e in entries]}

    @app.post("/classes", status_code=201, dependencies=[Depends(check_write)])
    async def add_class(request: Request) -> dict:
        """Multipart: ``name``, ``boxes`` (JSON list of [x1, y1, x2, y2], one per image), ``images`` (1-K files),
        optional ``replace`` ("true")."""
        form, images, boxes = await shots_form(request, "POST /classes", "name, boxes (JSON), images (files)")
        name = form.get("name")
        if not isinstance(name, str) or not name.strip():
            raise ValueError("field 'name': a non-empty class name is required")
        replace = str(form.get("replace", "false")).lower() == "true"
        await run(console.live.add_class, name.strip(), images, boxes, replace)
        return {"name": name.strip(), "shots": len(images), "classes": console.detector.classes}

    @app.post("/classes/{name:path}/shots", dependencies=[Depends(check_write)])
    async def add_shots(name: str, request: Request) -> dict:
        """Multipart: ``boxes`` (JSON list of [x1, y1, x2, y2], one per image), ``images`` (1-K files): more shots
        for a registered class, re-encoded over all of them (a detection marked right in the console)."""
        if name not in console.detector.classes:
            raise KeyError(f"no class named {name!r}; registered: {console.detector.classes}")
        _, images, boxes = await shots_form(request, "POST /classes/NAME/shots", "boxes (JSON), images (files)")
        shots = await run(console.live.add_shots, name, images, boxes)
        return {"name": name, "shots": shots, "added": len(images)}

    @app.post("/classes/{name:path}/negatives", dependencies=[Depends(check_write)])
    async def add_negatives(name: str, request: Request) -> dict:
        """Multipart: ``boxes`` (JSON list of [x1, y1, x2, y2], one per image), ``images`` (1-K files): regions that
        look like the class but are not (a detection marked wrong in the console); detections the relation head
        finds more like one of them than like the class are dropped from then on."""
        if name not in console.detector.classes:
            raise KeyError(f"no class named {name!r}; registered: {console.detector.classes}")
        _, images, boxes = await shots_form(request, "POST /classes/NAME/negatives", "boxes (JSON), images (files)")
        # the answer says whether the marked boxes went (at the console's threshold, on the frames they were marked on)
        marked = await run(console.live.mark_wrong, name, images, boxes, console.score_threshold)
        return {"name": name, "negatives": marked["negatives"], "added": len(images),
                "still_detected": marked["still_detected"]}

    @app.post("/undo", dependencies=[Depends(check_write)])
    async def undo() -> dict:
        """The classes put back as they were before the last change of this run (a second undo redoes it)."""
        what = await run(console.live.undo)
        return {"undone": what, "classes": console.detector.classes}

    @app.delete("/classes/{name:path}", dependencies=[Depends(check_write)])
    async def remove_class(name: str) -> dict:
        await run(console.live.remove_class, name)
        return {"removed": name, "classes": console.detector.classes}

    @app.get("/classes/{name:path}/supports", dependencies=[Depends(check_read)])
    async def supports(name: str) -> Response:
        entries = [e for e in console.detector.class_entries() if e.name == name]
        if not entries:
            raise KeyError(f"no class named {name!r}")
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            path = contact_sheet(entries, Path(tmp) / "s.png", thumb=96)
            return Response(path.read_bytes(), media_type="image/png")

    @app.get("/bank", dependencies=[Depends(check_read)])
    async def download_bank() -> Response:
        if not console.detector.classes:
            raise HTTPException(404, "no class registered")
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            await run(console.detector.save_classes, Path(tmp) / "b.classes")
            data = (Path(tmp) / "b.classes").read_bytes()
        return Response(data, media_type="application/octet-stream",
                        headers={"Content-Disposition": "attachment; filename=site.classes"})

    @app.post("/calibrate", dependencies=[Depends(check_write)])
    async def calibrate(request: Request) -> dict:
        """JSON ``{"rate": 0.01, "view": false}`` (both optional): calibrate every class's scores against the frames
        its shots were boxed on in this run, their boxed objects left out, and (``view``) the stream's last frame as
        one holding none of the classes; calibrated scores are reported from then on. ``rate``: false alarms per
        frame a class may raise at 0.3."""
        body = bounded_json(await read_body(request) or b"{}", "POST /calibrate (a JSON object, e.g. "
                            "{\"rate\": 0.01})", max_depth=2)
        if not isinstance(body, dict) or set(body) - {"rate", "view"}:
            raise ValueError("POST /calibrate accepts only {\"rate\": number, \"view\": bool}")
        rate = check_rate(body.get("rate", CALIBRATION_SHOT_FRAMES_RATE))
        view = strict_bool(body.get("view", False), "view")
        report = await run(console.live.calibrate, rate, console.view() if view else [])
        return {**report.to_json(), "calibrated_scores": console.live.calibrated_scores}

    @app.put("/settings", dependencies=[Depends(check_write)])
    async def settings(request: Request) -> dict:
        """JSON ``{"score_threshold": t, "calibrated_scores": bool}`` (either): the default threshold of /detect
        and of the stream; calibrated or raw scores (turning them on calibrates a class without a calibration from
        its shots)."""
        body = bounded_json(await read_body(request) or b"{}", "PUT /settings (a JSON object, e.g. "
                            "{\"score_threshold\": 0.3})", max_depth=2)
        if not isinstance(body, dict) or set(body) - {"score_threshold", "calibrated_scores"}:
            raise ValueError("PUT /settings accepts only {\"score_threshold\": number, \"calibrated_scores\": bool}")
        on = body.get("calibrated_scores")
        if on is not None and not isinstance(on, bool):
            raise ValueError(f"calibrated_scores: true or false, got {on!r}")
        t = threshold(str(body["score_threshold"])) if "score_threshold" in body else None
        if on is not None:
            await run(console.live.set_calibrated_scores, on)
        if t is not None:
            console.score_threshold = t
        return await get_settings()

    @app.get("/settings", dependencies=[Depends(check_read)])
    async def get_settings() -> dict:
        return {"score_threshold": console.score_threshold, "calibrated_scores": console.live.calibrated_scores}

    @app.post("/frames", status_code=202, dependencies=[Depends(check_write)])
    async def post_frame(request: Request) -> dict:
        """A frame for the live stream (latest-frame policy: one waiting frame, replaced and counted as dropped)."""
        image = await image_from_request(request)
        return {"seq": console.post_frame(image)}

    @app.get("/stream/latest", dependencies=[Depends(check_read)])
    async def latest() -> dict:
        with console.lock:
            item = dict(console.latest)
        return {k: v for k, v in item.items() if k not in ("jpeg", "raw_jpeg")}

    @app.get("/stream/frame.jpg", dependencies=[Depends(check_read)])
    async def frame(raw: bool = False) -> Response:
        with console.lock:
            data, seq = console.latest["raw_jpeg" if raw else "jpeg"], console.latest["seq"]
        if data is None:
            raise HTTPException(404, "no frame yet: POST /frames or start with --source")
        # the frame's number, so a client can pair it with that frame's detections (GET /stream/latest)
        return Response(data, media_type="image/jpeg", headers={"Cache-Control": "no-store", "X-Frame-Seq": str(seq)})

    @app.get("/stream", dependencies=[Depends(check_read)])
    async def stream(request: Request) -> StreamingResponse:
        """Server-sent events: one ``data:`` line of JSON (seq, detections, ms) per processed frame."""
        async def events():
            last = -1
            while not await request.is_disconnected():
                with console.lock:
                    item = console.latest
                if item["seq"] != last and item["jpeg"] is not None:
                    last = item["seq"]
                    yield "data: " + json.dumps({k: v for k, v in item.items() if k not in ("jpeg", "raw_jpeg")}) \
                          + "\n\n"
                await asyncio.sleep(0.05)
        return StreamingResponse(events(), media_type="text/event-stream", headers={"Cache-Control": "no-store"})

    @app.get("/", response_class=HTMLResponse, dependencies=[Depends(check_read)])
    async def page() -> HTMLResponse:
        return HTMLResponse((STATIC / "index.html").read_text())

    @app.get("/static/{name}", dependencies=[Depends(check_read)])
    async def static(name: str) -> FileResponse:
        path = (STATIC / name).resolve()
        if path.parent != STATIC.resolve() or not path.is_file():
            raise HTTPException(404, f"no static file {name!r}")
        return FileResponse(path)

    return app
