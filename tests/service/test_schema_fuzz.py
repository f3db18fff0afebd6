"""Property-based checks of the console's OpenAPI schema (schemathesis strategies driven by hypothesis): no
generated request gets a 500, with or without the token. (schemathesis' own pytest plugin does not load under this
pytest, so the operations' strategies are driven directly.)"""
from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings

schemathesis = pytest.importorskip("schemathesis")

from airdet.api import Detector  # noqa: E402
from airdet.service import ServiceConfig, create_app  # noqa: E402
from airdet.service.state import Console  # noqa: E402
from tests.fixtures import scene_frames, tiny_detector  # noqa: E402

TOKEN = "s" * 24


@pytest.mark.slow
def test_no_generated_request_gets_a_server_error(tmp_path):
    _, ckpt, _ = tiny_detector(tmp_path)
    console = Console(Detector.from_checkpoint(ckpt), tmp_path / "fuzz.classes")
    console.live.add_class("star", scene_frames(1), [[10, 10, 60, 60]])
    app = create_app(console, ServiceConfig(token=TOKEN, max_upload_bytes=2**20, max_pixels=10**6))
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    tried = {}
    try:
        for result in schema.get_all_operations():
            op = result.ok()
            if op.path == "/stream":  # an endless event stream
                continue

            @given(case=op.as_strategy())
            @settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck), database=None)
            def check(case):
                for headers in ({}, {"Authorization": f"Bearer {TOKEN}"}):
                    r = case.call(headers=headers)
                    tried[f"{op.method.upper()} {op.path}"] = tried.get(f"{op.method.upper()} {op.path}", 0) + 1
                    assert r.status_code < 500, (op.method, case.formatted_path, r.status_code, r.text[:300])

            check()
    finally:
        console.close()
    print(f"schema fuzz: {sum(tried.values())} requests over {len(tried)} operations")
    assert len(tried) >= 12, tried  # every operation but the stream was exercised


@pytest.mark.slow
def test_generated_multipart_and_json_bodies_get_no_server_error(tmp_path):
    """The bodies the schema does not describe (the endpoints read them from the request): POST /classes' multipart
    form and PUT /settings' JSON, generated as any text, nested JSON and arbitrary bytes."""
    import io
    import json

    import numpy as np
    from fastapi.testclient import TestClient
    from hypothesis import strategies as st
    from PIL import Image

    _, ckpt, _ = tiny_detector(tmp_path)
    console = Console(Detector.from_checkpoint(ckpt), tmp_path / "fuzz.classes")
    client = TestClient(create_app(console, ServiceConfig(token=TOKEN, max_upload_bytes=2**18, max_pixels=10**6)),
                        raise_server_exceptions=False)
    auth = {"Authorization": f"Bearer {TOKEN}"}
    buf = io.BytesIO()
    Image.fromarray(np.zeros((40, 50, 3), np.uint8)).save(buf, format="PNG")
    valid_png = buf.getvalue()
    json_values = st.recursive(st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers() | st.text(max_size=20),
                               lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner,
                                                                                           max_size=5), max_leaves=30)
    try:
        @given(name=st.text(max_size=300), boxes=json_values.map(json.dumps) | st.text(max_size=200),
               images=st.lists(st.sampled_from([valid_png, b"", b"\x89PNG\r\n\x1a\n", b"GIF89a"]) | st.binary(max_size=300),
                               max_size=3))
        @settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def classes(name, boxes, images):
            files = [("images", (f"{i}.png", data, "image/png")) for i, data in enumerate(images)]
            r = client.post("/classes", data={"name": name, "boxes": boxes}, files=files or None, headers=auth)
            assert r.status_code < 500, (name[:40], boxes[:80], r.status_code, r.text[:200])

        @given(body=json_values.map(json.dumps) | st.binary(max_size=200))
        @settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def put_settings(body):
            r = client.put("/settings", content=body, headers={**auth, "Content-Type": "application/json"})
            assert r.status_code < 500, (body[:80], r.status_code, r.text[:200])

        classes()
        put_settings()
    finally:
        console.close()
