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
    console.add_class("star", scene_frames(1), [[10, 10, 60, 60]])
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
