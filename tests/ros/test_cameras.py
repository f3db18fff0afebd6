"""Several cameras behind one live detector (``airdet.ros.cameras``, what the ROS 2 node runs): newest frame per
camera, the waiting frames detected in one batch, recent frames by stamp, a failing batch costing its frames."""
from __future__ import annotations

import numpy as np
import pytest

from airdet.api import Detector
from airdet.live import LiveDetector
from airdet.ros.cameras import CameraHub
from tests.fixtures import scene_frames, tiny_detector


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return tiny_detector(tmp_path_factory.mktemp("cameras"))[1]


def test_the_newest_frame_of_every_camera_in_one_batch(ckpt, monkeypatch):
    live = LiveDetector(Detector.from_checkpoint(ckpt))
    hub = CameraHub(live, ["/a", "/b"], score_threshold=0.0, annotate=True, recent=2)
    frames = scene_frames(4, seed=7)
    hub.submit("/a", frames[0], (1, 0))
    assert hub.step(timeout=0.01) == []  # no class yet
    live.add_class("star", [hub.frame("/a")], [[10, 10, 60, 60]])
    calls = []
    real = live.detector.detect_batch
    monkeypatch.setattr(live.detector, "detect_batch", lambda images, t: calls.append(len(images)) or real(images, t))
    for s, f in enumerate(frames[:3]):
        hub.submit("/a", f, (10 + s, 0), "cam_a")
    hub.submit("/b", frames[3], (20, 5), "cam_b")
    out = hub.step(timeout=0.01)
    assert calls == [2]  # both cameras' waiting frames, one engine call
    assert [(o.camera, o.stamp, o.frame_id) for o in out] == [("/a", (12, 0), "cam_a"), ("/b", (20, 5), "cam_b")]
    want = live.detector.detect(frames[2], 0.0)
    np.testing.assert_allclose(out[0].detections.boxes_xyxy, want.boxes_xyxy, atol=1e-3)
    assert out[0].annotated.shape == frames[2].shape
    d = hub.diagnostics()["cameras"]
    assert (d["/a"]["received"], d["/a"]["dropped"], d["/a"]["processed"]) == (4, 2, 1)
    # the recent frames by stamp: what an operator's boxes lie on
    assert hub.frame("/a", (11, 0)) is frames[1] and hub.frame("/a") is frames[2]
    with pytest.raises(ValueError, match="no frame of /a at stamp 10"):
        hub.frame("/a", (10, 0))  # only the last 2 are kept
    with pytest.raises(ValueError, match="unknown camera"):
        hub.frame("/c")


def test_a_failing_batch_costs_its_frames_and_the_hub_goes_on(ckpt, monkeypatch):
    live = LiveDetector(Detector.from_checkpoint(ckpt))
    hub = CameraHub(live, ["/a"], score_threshold=0.0)
    frames = scene_frames(2, seed=8)
    hub.submit("/a", frames[0], (1, 0))
    live.add_class("star", [hub.frame()], [[10, 10, 60, 60]])
    real = live.detector.detect_batch

    def once(*args):
        monkeypatch.setattr(live.detector, "detect_batch", real)
        raise RuntimeError("engine failed")

    monkeypatch.setattr(live.detector, "detect_batch", once)
    assert hub.step(timeout=0.01) == []
    assert hub.stats["/a"].failed == 1 and "engine failed" in hub.stats["/a"].last_error
    hub.submit("/a", frames[1], (2, 0))
    assert [o.stamp for o in hub.step(timeout=0.01)] == [(2, 0)]


def test_one_camera_per_call_takes_the_cameras_in_turn(ckpt, monkeypatch):
    live = LiveDetector(Detector.from_checkpoint(ckpt))
    hub = CameraHub(live, ["/a", "/b"], score_threshold=0.0, batch=False)
    frames = scene_frames(3, seed=9)
    hub.submit("/a", frames[0], (1, 0))
    live.add_class("star", [hub.frame("/a")], [[10, 10, 60, 60]])
    calls = []
    real = live.detector.detect_batch
    monkeypatch.setattr(live.detector, "detect_batch", lambda images, t: calls.append(len(images)) or real(images, t))
    hub.submit("/b", frames[1], (2, 0))
    # /a's frame waited longest: it goes first, /b's waits for the next call; a newer /a frame waits behind /b's
    assert [o.camera for o in hub.step(timeout=0.01)] == ["/a"]
    hub.submit("/a", frames[2], (3, 0))
    assert [o.camera for o in hub.step(timeout=0.01)] == ["/b"]
    assert [(o.camera, o.stamp) for o in hub.step(timeout=0.01)] == [("/a", (3, 0))]
    assert calls == [1, 1, 1] and hub.step(timeout=0.01) == []
