"""The console service over real HTTP semantics (FastAPI's TestClient): auth, limits, persistence, the stream."""
from __future__ import annotations

import io
import json
import threading
import time

import numpy as np
import torch
import pytest
from PIL import Image

pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402

from airdet.api import Detector  # noqa: E402
from airdet.cli import main  # noqa: E402
from airdet.service import ServiceConfig, create_app  # noqa: E402
from airdet.service.state import Console  # noqa: E402
from tests.fixtures import scene_frames, tiny_detector  # noqa: E402

TOKEN = "t" * 24
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def png(rgb: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    return buf.getvalue()


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    _, ckpt, _ = tiny_detector(tmp_path_factory.mktemp("svc"))
    return ckpt


@pytest.fixture
def service(model, tmp_path):
    console = Console(Detector.from_checkpoint(model), tmp_path / "site.classes")
    client = TestClient(create_app(console, ServiceConfig(token=TOKEN, max_upload_bytes=2**20, max_pixels=10**6)))
    yield client, console, tmp_path / "site.classes"
    console.close()


def add(client, name="star", frames=None, boxes=None, headers=AUTH):
    frames = frames or scene_frames(2, seed=9)
    boxes = boxes or [[10, 10, 60, 60], [20, 20, 90, 80]]
    files = [("images", (f"{i}.png", png(f), "image/png")) for i, f in enumerate(frames)]
    return client.post("/classes", data={"name": name, "boxes": json.dumps(boxes)}, files=files, headers=headers)


def test_classes_detect_and_persistence(service, model):
    client, console, bank = service
    health = client.get("/health").json()
    assert health["status"] == "ok" and health["classes"] == 0 and health["stream"]["running"]
    frame = scene_frames(1, seed=3)[0]
    r = client.post("/detect", files={"image": ("q.png", png(frame), "image/png")}, headers=AUTH)
    assert r.status_code == 409 and "no class registered" in r.json()["detail"]
    r = add(client)
    assert r.status_code == 201 and r.json()["classes"] == ["star"]
    assert bank.is_file()
    assert client.get("/classes").json() == {"classes": [{"name": "star", "shots": 2, "negatives": 0}]}
    r = client.get("/classes/star/supports")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    ref = Detector.from_checkpoint(model)
    ref.load_classes(bank)
    want = ref.detect(frame, score_threshold=0.0)
    for body in ({"files": {"image": ("q.png", png(frame), "image/png")}},
                 {"content": png(frame), "headers": {"Content-Type": "image/png"}}):
        headers = {**AUTH, **body.pop("headers", {})}
        r = client.post("/detect", params={"score_threshold": 0}, headers=headers, **body)
        assert r.status_code == 200, r.text
        got = r.json()["detections"]
        assert len(got) == len(want)
        np.testing.assert_allclose([d["box"] for d in got], want.boxes_xyxy, atol=0.06)
    # a restart reloads the bank; removing the last class removes the file
    again = Console(Detector.from_checkpoint(model), bank)
    assert again.detector.classes == ["star"]
    again.close()
    assert client.delete("/classes/star", headers=AUTH).status_code == 200
    assert not bank.exists()
    assert client.delete("/classes/star", headers=AUTH).status_code == 404
    assert client.get("/bank").status_code == 404


def test_auth(service, model, tmp_path):
    client, _, _ = service
    assert add(client, headers={}).status_code == 401
    assert add(client, headers={"Authorization": "Bearer wrong-token-000000"}).status_code == 401
    assert client.get("/classes").status_code == 200  # reads are open on loopback
    console = Console(Detector.from_checkpoint(model), None)
    remote = TestClient(create_app(console, ServiceConfig(token=TOKEN, auth_reads=True)))
    assert remote.get("/classes").status_code == 401
    assert remote.get("/classes", headers=AUTH).status_code == 200
    assert remote.get("/classes", params={"token": TOKEN}).status_code == 200
    # a supervisor's probe still gets the status, the details only with the token; the schema is a read
    assert remote.get("/health").status_code == 200 and set(remote.get("/health").json()) == {"status"}
    assert "stream" in remote.get("/health", headers=AUTH).json()
    assert remote.get("/openapi.json").status_code == 401
    assert "/detect" in remote.get("/openapi.json", headers=AUTH).json()["paths"]
    assert "/detect" in client.get("/openapi.json").json()["paths"]  # open where reads are
    console.close()


def test_token_reads_on_loopback_closes_every_read(model):
    console = Console(Detector.from_checkpoint(model), None)
    local = TestClient(create_app(console, ServiceConfig(token=TOKEN, auth_reads=True, loopback=True)))
    for path in ("/classes", "/bank", "/stream/frame.jpg", "/", "/settings", "/metrics"):
        r = local.get(path)
        assert r.status_code == 401 and "--token-reads" in r.json()["detail"], path
    assert local.get("/classes", params={"token": TOKEN}).status_code == 200
    console.close()


def test_every_answer_carries_the_security_headers(service):
    client, _, _ = service
    for r in (client.get("/"), client.get("/classes"), client.get("/health"), add(client, headers={})):
        assert r.headers["x-content-type-options"] == "nosniff" and r.headers["x-frame-options"] == "DENY"
        assert "frame-ancestors 'none'" in r.headers["content-security-policy"]
        assert r.headers["referrer-policy"] == "no-referrer"


def test_limits_and_bad_input_are_4xx_with_a_message(service):
    client, console, bank = service
    big = np.zeros((1200, 1000, 3), np.uint8)  # 1.2 MP > the 1 MP limit, small as a PNG
    cases = [
        (client.post("/detect", content=png(big), headers={**AUTH, "Content-Type": "image/png"}), 413,
         "over the limit"),
        (client.post("/detect", content=b"\x00" * (2**20 + 70_000), headers={**AUTH, "Content-Type": "image/png"}),
         413, "upload limit"),
        (client.post("/detect", content=b"not an image", headers={**AUTH, "Content-Type": "image/png"}), 415,
         "not a decodable image"),
        (client.post("/detect", content=b"x", headers={**AUTH, "Content-Type": "text/plain"}), 415, "multipart"),
        (add(client, boxes=[[0, 0, 500, 500], [1, 1, 5, 5]]), 422, "outside"),
        (add(client, boxes=[[0, 0, 10, 10]]), 422, "one box per image"),
        (add(client, name=" "), 422, "non-empty class name"),
        (client.post("/classes", data={"name": "a", "boxes": "[[0,0,5,5]]"}, headers=AUTH), 422, "at least one"),
        (client.put("/settings", content=b'{"score_threshold": 3}', headers=AUTH), 422, "score_threshold"),
        (client.get("/classes/nope/supports"), 404, "no class named"),
        (client.get("/stream/frame.jpg"), 404, "no frame yet"),
    ]
    for r, status, text in cases:
        assert r.status_code == status, (r.status_code, r.text)
        assert text in r.json()["detail"]
    assert console.detector.classes == [] and not bank.exists()


def test_stream_keeps_the_latest_frame_and_counts_drops(service):
    client, console, _ = service
    assert add(client).status_code == 201
    frames = scene_frames(4, seed=11)
    for i in range(40):
        assert client.post("/frames", content=png(frames[i % 4]), headers={**AUTH, "Content-Type": "image/png"}
                           ).status_code == 202
    deadline = time.time() + 30
    while time.time() < deadline and client.get("/stream/latest").json()["seq"] != 40:
        time.sleep(0.05)
    m = client.get("/metrics").json()
    assert client.get("/stream/latest").json()["seq"] == 40
    assert m["frames_posted"] == 40 and m["frames_done"] + m["frames_dropped"] == 40 and m["frames_dropped"] > 0
    r = client.get("/stream/frame.jpg")
    assert r.status_code == 200 and r.content[:2] == b"\xff\xd8"


def test_health_answers_while_a_detect_runs(service, monkeypatch):
    client, console, _ = service
    assert add(client).status_code == 201
    real = console.detect

    def slow(*args, **kwargs):
        time.sleep(1.5)
        return real(*args, **kwargs)

    monkeypatch.setattr(console, "detect", slow)
    frame = png(scene_frames(1)[0])
    done = []
    t = threading.Thread(target=lambda: done.append(
        client.post("/detect", content=frame, headers={**AUTH, "Content-Type": "image/png"}).status_code))
    t.start()
    time.sleep(0.3)
    t0 = time.perf_counter()
    assert client.get("/health").status_code == 200
    assert time.perf_counter() - t0 < 0.5 and not done
    t.join()
    assert done == [200]


def test_a_source_feeds_the_stream(service, tmp_path):
    from airdet.service.server import feed

    client, console, _ = service
    assert add(client).status_code == 201
    frames = tmp_path / "frames"
    frames.mkdir()
    for i, f in enumerate(scene_frames(5, seed=12)):
        Image.fromarray(f).save(frames / f"{i}.png")
    thread = feed(console, str(frames), max_fps=50, loop=False)
    thread.join(timeout=30)
    deadline = time.time() + 30
    while time.time() < deadline and console.metrics()["frames_done"] + console.metrics()["frames_dropped"] < 5:
        time.sleep(0.05)
    m = console.metrics()
    assert m["frames_posted"] == 5 and m["frames_done"] + m["frames_dropped"] == 5 and m["frames_done"] >= 1
    assert client.get("/stream/latest").json()["seq"] == 5  # the last frame is always processed


def test_a_recording_plays_at_the_playback_rate_and_loops_until_stopped(service, tmp_path):
    import threading

    from airdet.service.server import feed

    _, console, _ = service
    frames = tmp_path / "frames"
    frames.mkdir()
    for i, f in enumerate(scene_frames(2, seed=12)):
        Image.fromarray(f).save(frames / f"{i}.png")
    stop = threading.Event()
    t0 = time.perf_counter()
    thread = feed(console, str(frames), max_fps=20, stop=stop)  # loops by default: 2 frames, over and over
    while console.metrics()["frames_posted"] < 5 and time.perf_counter() - t0 < 20:
        time.sleep(0.01)
    stop.set()
    thread.join(timeout=10)
    assert not thread.is_alive() and console.metrics()["frames_posted"] >= 5  # past the folder's 2 frames
    assert time.perf_counter() - t0 >= 4 / 20  # at most 20 frames a second


def test_a_frame_that_fails_costs_that_frame_only_and_health_reports_it(service, monkeypatch):
    import airdet.service.state as state

    client, console, _ = service
    assert add(client).status_code == 201
    real, calls = state.draw_detections, []

    def fail_once(image, dets, *a, **k):
        calls.append(1)
        if len(calls) == 1:
            raise ValueError("a class name no font can draw")
        return real(image, dets, *a, **k)
    monkeypatch.setattr(state, "draw_detections", fail_once)
    frames = scene_frames(2, seed=4)
    console.post_frame(frames[0])
    deadline = time.time() + 30
    while time.time() < deadline and console.stream_status()["frames_failed"] < 1:
        time.sleep(0.05)
    console.post_frame(frames[1])
    while time.time() < deadline and console.metrics()["frames_done"] < 1:
        time.sleep(0.05)
    status = client.get("/health").json()["stream"]
    assert status["running"] and status["frames_failed"] == 1 and "no font" in status["last_error"]
    assert console.metrics()["frames_done"] == 1  # the stream went on after the failed frame


def test_an_image_the_stream_cannot_encode_is_refused_at_upload(service):
    client, _, _ = service
    r = client.post("/frames", content=png(np.zeros((1, 70000, 3), np.uint8)), headers={**AUTH,
                    "Content-Type": "image/png"})
    assert r.status_code == 422 and "each side must be 1 to 65500" in r.json()["detail"]


def test_a_loopback_console_refuses_other_host_names(model, tmp_path):
    from airdet.service.auth import allowed_host_names

    console = Console(Detector.from_checkpoint(model))
    cfg = ServiceConfig(token=TOKEN, allowed_hosts=frozenset(allowed_host_names("127.0.0.1")))
    client = TestClient(create_app(console, cfg), base_url="http://127.0.0.1:8000")
    try:
        assert client.get("/classes").status_code == 200
        for host in ("localhost:8000", "[::1]:8000", "127.0.0.1"):
            assert client.get("/classes", headers={"Host": host}).status_code == 200, host
        for path in ("/classes", "/bank", "/metrics", "/stream/frame.jpg?raw=true"):
            r = client.get(path, headers={"Host": "evil.example"})
            assert r.status_code == 421 and "not a name this console is bound to" in r.json()["detail"], path
    finally:
        console.close()


def test_loopback_is_decided_by_the_addresses_bound():
    from airdet.service.auth import host_name, is_loopback

    assert not is_loopback("") and not is_loopback("0.0.0.0") and not is_loopback("::")
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("[::1]") and is_loopback("localhost")
    assert host_name("[::1]:8000") == "[::1]" and host_name("LocalHost:80") == "localhost" and host_name("::1") == "::1"


def test_any_accepted_name_can_be_deleted_and_its_supports_read(service):
    client, console, _ = service
    assert add(client, name="a/b").status_code == 201
    assert client.get("/classes/a%2Fb/supports", headers=AUTH).status_code == 200
    r = client.delete("/classes/a%2Fb", headers=AUTH)
    assert r.status_code == 200 and r.json()["classes"] == []
    assert add(client, name="bad\u0007bell").status_code == 422


def test_deeply_nested_or_huge_json_is_refused_before_parsing(service):
    client, _, _ = service
    huge, deep = "[" * 100_000 + "]" * 100_000, "[" * 1000 + "]" * 1000
    r = client.put("/settings", content=huge, headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 422 and "over the limit of 65536" in r.json()["detail"]
    r = client.put("/settings", content=deep, headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 422 and "nested deeper than 2" in r.json()["detail"]
    files = [("images", ("0.png", png(scene_frames(1, seed=2)[0]), "image/png"))]
    r = client.post("/classes", data={"name": "x", "boxes": deep}, files=files, headers=AUTH)
    assert r.status_code == 422 and "nested deeper than 3" in r.json()["detail"]
    r = client.put("/settings", content='{"score_threshold": "[[["}', headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 422  # brackets inside a string do not count as nesting; the value is still refused
    assert client.put("/settings", content='{"score_threshold": 0.4}', headers=AUTH).status_code == 200


def test_a_failed_bank_save_changes_nothing_in_memory_or_on_disk(service, monkeypatch):
    client, console, bank = service
    assert add(client, name="a").status_code == 201 and add(client, name="b").status_code == 201
    before, on_disk = client.get("/classes").json(), bank.read_bytes()
    prototype = console.detector.class_entries()[0].prototype.roi.clone()

    def disk_full(path):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(console.detector, "save_classes", disk_full)
    r_replace = client.post("/classes", data={"name": "a", "boxes": json.dumps([[5, 5, 40, 40]]), "replace": "true"},
                            files=[("images", ("0.png", png(scene_frames(1, seed=12)[0]), "image/png"))], headers=AUTH)
    r_new = add(client, name="c")
    r_delete = client.delete("/classes/b", headers=AUTH)
    for r in (r_replace, r_new, r_delete):
        assert r.status_code == 507 and "No space left on device; nothing was changed" in r.json()["detail"]
    assert client.get("/classes").json() == before and bank.read_bytes() == on_disk
    assert torch.equal(console.detector.class_entries()[0].prototype.roi, prototype)  # the old "a", not the new


def test_multipart_uploads_are_refused_from_content_length_and_while_they_arrive(service):
    client, _, _ = service  # max_upload_bytes = 1 MiB in this fixture
    big = b"\0" * (3 * 2**20)
    r = client.post("/detect", files={"image": ("q.png", big, "image/png")}, headers=AUTH)
    assert r.status_code == 413 and "over the limit" in r.json()["detail"]

    def chunks():  # no Content-Length: the limit applies while the body is read
        yield b"--xx\r\nContent-Disposition: form-data; name=\"image\"; filename=\"q.png\"\r\n\r\n"
        for _ in range(40):
            yield b"\0" * 2**17
        yield b"\r\n--xx--\r\n"
    r = client.post("/detect", content=chunks(), headers={**AUTH, "Content-Type": "multipart/form-data; boundary=xx"})
    assert r.status_code == 413 and "over the limit" in r.json()["detail"]


def test_a_decompression_bomb_upload_is_413(service):
    client, _, _ = service
    buf = io.BytesIO()
    Image.new("1", (20_000, 20_000)).save(buf, format="PNG")  # 400 Mpx of 1-bit pixels: a few kB of file
    r = client.post("/detect", content=buf.getvalue(), headers={**AUTH, "Content-Type": "image/png"})
    assert r.status_code == 413 and ("bomb" in r.json()["detail"] or "over the limit" in r.json()["detail"])


def test_the_answer_to_wrong_says_whether_the_marked_box_went(service):
    client, console, _ = service
    assert add(client).status_code == 201
    console.score_threshold = 0.0  # every detection of the tiny model counts
    frame = scene_frames(1, seed=5)[0]
    dets = client.post("/detect", files={"image": ("q.png", png(frame), "image/png")}, headers=AUTH).json()
    box = dets["detections"][0]["box"] if dets["detections"] else [10, 10, 60, 60]
    r = client.post("/classes/star/negatives", data={"boxes": json.dumps([box])},
                    files=[("images", ("f.png", png(frame), "image/png"))], headers=AUTH)
    assert r.status_code == 200, r.text
    answer = r.json()
    assert set(answer) == {"name", "negatives", "added", "still_detected"} and answer["negatives"] == 1
    # what it reports is what a detection on that frame shows now
    after = client.post("/detect", files={"image": ("q.png", png(frame), "image/png")}, headers=AUTH).json()
    x1, y1, x2, y2 = box

    def iou(b):
        iw, ih = max(min(x2, b[2]) - max(x1, b[0]), 0), max(min(y2, b[3]) - max(y1, b[1]), 0)
        return iw * ih / ((x2 - x1) * (y2 - y1) + (b[2] - b[0]) * (b[3] - b[1]) - iw * ih)
    covered = any(d["name"] == "star" and iou(d["box"]) >= 0.5 for d in after["detections"])
    assert answer["still_detected"] == int(covered)


def test_a_detection_marked_right_becomes_a_shot_and_survives_a_restart(service, model):
    client, console, bank = service
    assert add(client).status_code == 201
    frame = scene_frames(1, seed=3)[0]
    files = [("images", ("f.png", png(frame), "image/png"))]
    r = client.post("/classes/star/shots", data={"boxes": json.dumps([[5, 5, 70, 70]])}, files=files)
    assert r.status_code == 401  # a write needs the token
    r = client.post("/classes/star/shots", data={"boxes": json.dumps([[5, 5, 70, 70]])}, files=files, headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.json() == {"name": "star", "shots": 3, "added": 1}
    assert client.get("/classes").json() == {"classes": [{"name": "star", "shots": 3, "negatives": 0}]}
    again = Console(Detector.from_checkpoint(model), bank)  # on disk before the answer
    assert [e.shots for e in again.detector.class_entries()] == [3]
    again.close()
    before = bank.read_bytes()
    for name, boxes, code, message in (("ring", [[5, 5, 70, 70]], 404, "no class named 'ring'"),
                                       ("star", [[5, 5, 7000, 70]], 422, "outside"),
                                       ("star", [[5, 5, 70, 70], [1, 1, 9, 9]], 422, "one box per image")):
        r = client.post(f"/classes/{name}/shots", data={"boxes": json.dumps(boxes)}, files=files, headers=AUTH)
        assert r.status_code == code and message in r.json()["detail"], r.text
    assert bank.read_bytes() == before


def test_undo_puts_the_last_change_back_on_disk_and_a_second_undo_redoes_it(service, model):
    client, console, bank = service
    r = client.post("/undo", headers=AUTH)
    assert r.status_code == 422 and "nothing to undo" in r.json()["detail"]
    assert add(client).status_code == 201

    def on_disk():  # what the bank file holds: each class's name, shots and support crops
        d = Detector.from_checkpoint(model)
        d.load_classes(bank)
        return [(e.name, e.shots, e.supports.crops) for e in d.class_entries()]

    def same(a, b):
        return len(a) == len(b) and all(x[:2] == y[:2] and np.array_equal(x[2], y[2]) for x, y in zip(a, b))

    two_shots = on_disk()
    frame = scene_frames(1, seed=3)[0]
    files = [("images", ("f.png", png(frame), "image/png"))]
    assert client.post("/classes/star/shots", data={"boxes": json.dumps([[5, 5, 70, 70]])}, files=files,
                       headers=AUTH).status_code == 200
    assert client.post("/undo").status_code == 401  # a write needs the token
    r = client.post("/undo", headers=AUTH)
    assert r.status_code == 200 and r.json() == {"undone": "add 1 shot to 'star'", "classes": ["star"]}
    assert client.get("/classes").json()["classes"][0]["shots"] == 2
    again = Console(Detector.from_checkpoint(model), bank)  # saved as any change is
    assert [e.shots for e in again.detector.class_entries()] == [2]
    again.close()
    assert client.post("/undo", headers=AUTH).json()["undone"] == "undo of: add 1 shot to 'star'"
    assert client.get("/classes").json()["classes"][0]["shots"] == 3
    # a class replaced from the page, then undone: the earlier class is back on disk
    client.post("/undo", headers=AUTH)
    assert same(on_disk(), two_shots)
    r = add(client, frames=scene_frames(1, seed=4), boxes=[[30, 30, 80, 80]])
    assert r.status_code == 422 and "replace" in r.json()["detail"]
    files = [("images", ("0.png", png(scene_frames(1, seed=4)[0]), "image/png"))]
    r = client.post("/classes", data={"name": "star", "boxes": json.dumps([[30, 30, 80, 80]]), "replace": "true"},
                    files=files, headers=AUTH)
    assert r.status_code == 201 and r.json()["shots"] == 1
    assert client.post("/undo", headers=AUTH).json()["undone"] == "replace class 'star'"
    assert same(on_disk(), two_shots)
    # the shell's undo (`airdet classes undo`) takes back the console's last change too: here it redoes the replace
    assert main(["classes", "undo", "--bank", str(bank)]) == 0
    assert [x[:2] for x in on_disk()] == [("star", 1)]


def test_calibrate_on_the_boxed_frames_and_switch_calibrated_scores(service, model):
    client, console, bank = service
    r = client.post("/calibrate", content=b"{}", headers=AUTH)
    assert r.status_code == 422 and "no class registered" in r.json()["detail"]
    assert add(client).status_code == 201
    assert client.get("/settings", headers=AUTH).json() == {"score_threshold": 0.3, "calibrated_scores": False}
    for body in (b'{"rate": 0}', b'{"rate": "high"}', b'{"view": "yes"}', b'{"frames": 3}', b"[1]"):
        r = client.post("/calibrate", content=body, headers=AUTH)
        assert r.status_code == 422, body
    r = client.post("/calibrate", content=b'{"view": true}', headers=AUTH)
    assert r.status_code == 422 and "no frame yet" in r.json()["detail"]
    assert client.post("/calibrate", content=b"{}").status_code == 401
    before = bank.read_bytes()
    r = client.post("/calibrate", content=b'{"rate": 0.5}', headers=AUTH)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["frames"] == 2 and set(out["shifts"]) == {"star"} and out["calibrated_scores"]
    assert bank.read_bytes() != before  # the calibration is in the saved bank
    again = Detector.from_checkpoint(model)
    again.load_classes(bank)
    assert again.class_entries()[0].calibration == pytest.approx(out["shifts"]["star"])
    r = client.put("/settings", content=b'{"calibrated_scores": false}', headers=AUTH)
    assert r.json() == {"score_threshold": 0.3, "calibrated_scores": False} and not console.detector.calibrated_scores
    assert client.put("/settings", content=b'{"calibrated_scores": 1}', headers=AUTH).status_code == 422
    r = client.put("/settings", content=b'{"calibrated_scores": true, "score_threshold": 0.4}', headers=AUTH)
    assert r.json() == {"score_threshold": 0.4, "calibrated_scores": True}


def test_the_model_queue_is_bounded_with_a_503(tmp_path, monkeypatch):
    import threading

    from airdet.service import state

    monkeypatch.setattr(state, "MAX_PENDING", 2)
    det = Detector.from_checkpoint(tiny_detector(tmp_path)[1])
    console = state.Console(det)
    gate = threading.Event()
    try:
        console.submit(gate.wait)
        console.submit(gate.wait)
        with pytest.raises(state.UploadError, match="2 requests are waiting") as e:
            console.submit(gate.wait)
        assert e.value.status == 503
        gate.set()
        console.model_thread.submit(lambda: None).result(timeout=10)
        assert console.submit(lambda: 1).result(timeout=10) == 1  # room again once the queue drains
    finally:
        gate.set()
        console.close()
