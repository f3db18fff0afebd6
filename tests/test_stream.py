"""The detection loop: live mode against a camera faster than the detector, Ctrl-C, and tracking."""
from __future__ import annotations

import json
import time

import numpy as np
import pytest

from airdet.sinks import CocoResultsSink, JsonlSink
from airdet.sources import Frame, LiveSource
from airdet.stream import run_stream
from airdet.structures import Detections
from tests.fixtures import scene_frames, tiny_detector


@pytest.fixture(scope="module")
def det(tmp_path_factory):
    return tiny_detector(tmp_path_factory.mktemp("stream"))[0]


class SceneCamera:
    """Scene frames, one every 2 ms (the tiny detector needs tens of ms), ``n`` in all."""

    def __init__(self, n: int) -> None:
        self.frames, self.n, self.i = scene_frames(4), n, 0

    def read(self):
        if self.i >= self.n:
            return False, None
        time.sleep(0.002)
        self.i += 1
        return True, self.frames[self.i % 4][:, :, ::-1].copy()

    def release(self):
        pass


def test_live_mode_processes_the_newest_frames_and_reports_drops(det, tmp_path):
    src = LiveSource(SceneCamera(300))
    summary = run_stream(det, src, [JsonlSink(tmp_path / "d.jsonl")], score_threshold=0.0, progress=False)
    lines = [json.loads(line) for line in (tmp_path / "d.jsonl").read_text().splitlines()]
    assert summary.frames == len(lines) >= 2
    assert summary.dropped == 300 - summary.frames > 0
    assert "dropped" in summary.text()
    indices = [line["index"] for line in lines]
    assert indices == sorted(indices) and indices[-1] >= 290  # it kept up with the newest frame


class InterruptedSource:
    """Three frames, then Ctrl-C."""

    kind, skipped = "images", []

    def __init__(self):
        self.closed = False

    def __len__(self):
        return 0

    def __iter__(self):
        for i, f in enumerate(scene_frames(3)):
            yield Frame(i, f, f"{i}.png")
        raise KeyboardInterrupt

    def close(self):
        self.closed = True


def test_ctrl_c_stops_cleanly_and_flushes_every_output(det, tmp_path):
    src = InterruptedSource()
    summary = run_stream(det, src, [JsonlSink(tmp_path / "d.jsonl"), CocoResultsSink(tmp_path / "r.json", det.classes)],
                         score_threshold=0.0, progress=False)
    assert summary.interrupted and summary.frames == 3 and src.closed
    assert len((tmp_path / "d.jsonl").read_text().splitlines()) == 3
    assert {r["image_id"] for r in json.loads((tmp_path / "r.json").read_text())} == {0, 1, 2}
    assert "Ctrl-C" in summary.text()


def test_tracker_keeps_ids_and_suppresses_one_frame_flickers():
    pytest.importorskip("supervision")
    from airdet.track import Tracker

    names = ["helmet", "vest"]
    tracker = Tracker(score_threshold=0.5, min_frames=2)
    ids, flicker_seen = [], False
    for t in range(12):
        boxes, scores, labels = [[10 + t, 10, 60 + t, 60]], [0.8 if t != 6 else 0.3], [0]  # a dip at t = 6
        boxes.append([100 + t, 100, 150 + t, 150])  # the same place, another class
        scores.append(0.7)
        labels.append(1)
        if t == 4:  # a one-frame false positive
            boxes.append([200, 20, 240, 60])
            scores.append(0.9)
            labels.append(0)
        dets = Detections(np.asarray(boxes, np.float32), np.asarray(scores, np.float32), np.asarray(labels), names)
        out, tids = tracker.update(dets)
        if t == 4:
            flicker_seen = any(b[0] == 200 for b in out.boxes_xyxy.tolist())
        if t == 6:  # reported with the detector's own score, not the tracker's rescaled one
            assert out.scores[out.labels == 0].tolist() == pytest.approx([0.3])
        if t >= 2:
            by_label = dict(zip(out.labels.tolist(), tids.tolist()))
            ids.append((by_label.get(0), by_label.get(1)))
    assert not flicker_seen
    helmet, vest = {a for a, _ in ids}, {b for _, b in ids}
    assert len(helmet) == 1 and None not in helmet  # kept through the low-score frame, one id throughout
    assert len(vest) == 1 and helmet != vest


def test_a_tracked_run_of_unrelated_stills_says_why_it_reports_fewer_detections(det, tmp_path):
    pytest.importorskip("supervision")
    from airdet.sources import ImageFiles
    from airdet.track import Tracker
    from PIL import Image

    for i, f in enumerate(scene_frames(4, seed=9)):
        Image.fromarray(f).save(tmp_path / f"{i}.png")
    plain = run_stream(det, ImageFiles(str(tmp_path)), [], score_threshold=0.05, progress=False)
    tracked = run_stream(det, ImageFiles(str(tmp_path)), [], score_threshold=0.05, progress=False,
                         tracker=Tracker(score_threshold=0.05, min_frames=5))
    assert sum(plain.detections.values()) > 0
    assert tracked.untracked == sum(plain.detections.values()) and sum(tracked.detections.values()) == 0
    assert "0 of them in confirmed tracks" in tracked.text() and "5 consecutive frames" in tracked.text()
    assert tracked.as_dict()["detections_before_tracking"] == tracked.untracked
    assert "tracking:" not in plain.text() and "detections_before_tracking" not in plain.as_dict()
