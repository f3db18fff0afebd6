"""The detection loop's outputs on their own: JSONL lines, COCO results readable by pycocotools, annotated frames."""
from __future__ import annotations

import json

import numpy as np
from PIL import Image
from pycocotools.coco import COCO

from airdet.sinks import CocoResultsSink, FramesSink, JsonlSink
from airdet.sinks.result import FrameResult
from airdet.sources import Frame
from airdet.structures import Detections


def result(index: int, name: str, boxes: list[list[float]], scores: list[float], labels: list[int]) -> FrameResult:
    dets = Detections(np.asarray(boxes, np.float32).reshape(-1, 4), np.asarray(scores, np.float32),
                      np.asarray(labels, np.int64), ["helmet", "vest"])
    return FrameResult(Frame(index, np.zeros((40, 60, 3), np.uint8), name, timestamp=1.5), dets, ms=3.0)


FRAMES = [result(0, "a", [[1, 2, 11, 22]], [0.9], [1]), result(1, "sub/b", [], [], []),
          result(2, "c", [[0, 0, 5, 5], [10, 10, 30, 30]], [0.5, 0.4], [0, 0])]


def test_jsonl_has_one_complete_line_per_frame_as_it_goes(tmp_path):
    sink = JsonlSink(tmp_path / "out" / "detections.jsonl")
    sink.write(FRAMES[0])
    first = (tmp_path / "out" / "detections.jsonl").read_text()  # on disk before close: nothing is buffered
    assert json.loads(first) == {"index": 0, "name": "a", "timestamp": 1.5, "height": 40, "width": 60,
                                 "detections": [{"box": [1.0, 2.0, 11.0, 22.0], "score": 0.9, "name": "vest"}], "ms": 3.0}
    for r in FRAMES[1:]:
        sink.write(r)
    sink.close()
    lines = (tmp_path / "out" / "detections.jsonl").read_text().splitlines()
    assert [json.loads(x)["index"] for x in lines] == [0, 1, 2]


def test_coco_results_load_in_pycocotools_with_their_categories(tmp_path):
    sink = CocoResultsSink(tmp_path / "results.json", ["helmet", "vest"])
    for r in FRAMES:
        sink.write(r)
    sink.close()
    cats = json.loads((tmp_path / "results.categories.json").read_text())
    gt = COCO()
    gt.dataset = {"images": cats["images"], "categories": cats["categories"], "annotations": []}
    gt.createIndex()
    dt = gt.loadRes(str(tmp_path / "results.json"))
    anns = dt.loadAnns(dt.getAnnIds())
    assert len(anns) == 3
    assert {(a["image_id"], a["category_id"]) for a in anns} == {(0, 2), (2, 1)}
    assert [a["bbox"] for a in anns if a["image_id"] == 0] == [[1.0, 2.0, 10.0, 20.0]]


def test_annotated_frames_keep_the_source_folders(tmp_path):
    sink = FramesSink(tmp_path / "frames")
    for r in FRAMES:
        sink.write(r)
    names = sorted(p.relative_to(tmp_path / "frames").as_posix() for p in (tmp_path / "frames").rglob("*.jpg"))
    assert names == ["a.jpg", "c.jpg", "sub/b.jpg"]
    assert Image.open(tmp_path / "frames" / "a.jpg").size == (60, 40)


def test_frames_of_one_name_and_two_formats_do_not_overwrite_each_other(tmp_path):
    sink = FramesSink(tmp_path / "frames")
    for i, name in enumerate(["a.jpg", "a.png", "a.JPG", "b"]):
        sink.write(result(i, name, [], [], []))
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == ["a.JPG", "a.jpg", "a.png.jpg", "b.jpg"]


def test_a_ros2_copy_keeps_the_input_bag_version_where_rosbags_writes_it(tmp_path):
    from airdet.sinks.rosbag import ros2_writable_version
    from tests.fixtures import scene_frames, write_bag

    for version in (8, 9):
        bag = write_bag(tmp_path / f"v{version}", scene_frames(1), ros2=True, version=version)
        assert ros2_writable_version(bag) == version
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 4\n")
    assert ros2_writable_version(tmp_path / "old") == 8  # the oldest rosbags writes
    (tmp_path / "none").mkdir()
    assert ros2_writable_version(tmp_path / "none") == 9
