"""The ROS node's transport-free core (what the rospy wrapper and an rclpy node call): no ROS needed."""
from __future__ import annotations

import numpy as np
import pytest

from airdet.api import Detector
from airdet.ros.core import DetectorNode
from tests.fixtures import scene_frames, tiny_detector


def shots(node: DetectorNode, verb: str, name, boxes, images=None, **kwargs):
    """A class verb as the ROS wrapper sends it: the boxes on ``images`` or on the last received frame."""
    return getattr(node.live, verb)(name, node.shot_images(name, boxes, images), boxes, **kwargs)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return tiny_detector(tmp_path_factory.mktemp("roscore"))[1]


def test_frames_in_detections_out_and_run_time_classes(ckpt, tmp_path):
    bank = tmp_path / "node.classes"
    node = DetectorNode(Detector.from_checkpoint(ckpt), bank, score_threshold=0.0)
    with pytest.raises(ValueError, match="no frame received yet"):
        shots(node, "add_class", "star", [[10, 10, 60, 60]])
    frames = scene_frames(3, seed=4)
    node.submit(frames[0], stamp=1, frame_id="cam")
    assert node.step(timeout=0.01) is None  # no class yet: nothing to detect
    node.submit(frames[1], stamp=2, frame_id="cam")
    # two shots on the last frame
    assert shots(node, "add_class", "star", [[10, 10, 60, 60], [20, 20, 90, 90]]) == ["star"]
    assert bank.is_file()
    for i, f in enumerate(frames):
        node.submit(f, stamp=10 + i, frame_id="cam")
    p = node.step(timeout=0.01)
    assert p.stamp == 12 and p.frame_id == "cam"  # the newest frame; the three waiting before it were dropped
    want = node.detector.detect(frames[2], score_threshold=0.0)
    np.testing.assert_allclose(p.detections.boxes_xyxy, want.boxes_xyxy)
    assert p.annotated.shape == frames[2].shape
    d = node.diagnostics()
    assert d["received"] == 5 and d["dropped"] == 3 and d["processed"] == 1 and d["classes"] == ["star"]
    again = DetectorNode(Detector.from_checkpoint(ckpt), bank)  # a restart keeps the classes
    assert again.classes() == ["star"]
    with pytest.raises(KeyError):
        again.live.remove_class("ring")
    assert again.live.remove_class("star") == [] and not bank.exists()
    with pytest.raises(ValueError, match="outside"):
        shots(node, "add_class", "bad", [[0, 0, 900, 900]])
    assert node.classes() == ["star"]


def test_airdet_ros_without_ros_is_one_line_naming_what_to_install(monkeypatch, capsys):
    import importlib.util

    import pytest

    from airdet.ros import launch

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "rospy" else real(name, *a))
    with pytest.raises(SystemExit) as e:
        launch.main()
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "'rospy' is not importable" in err and "apt-get install ros-core" in err and "Traceback" not in err


def test_add_shots_on_the_last_frame_is_saved(ckpt, tmp_path):
    from airdet.classes import read_header

    bank = tmp_path / "node.classes"
    node = DetectorNode(Detector.from_checkpoint(ckpt), bank, score_threshold=0.0)
    frames = scene_frames(2, seed=4)
    node.submit(frames[0], stamp=1, frame_id="cam")
    shots(node, "add_class", "star", [[10, 10, 60, 60]])
    node.submit(frames[1], stamp=2, frame_id="cam")
    assert shots(node, "add_shots", "star", [[20, 20, 90, 90], [5, 5, 50, 50]]) == 3
    assert read_header(bank)["shots"] == [3]
    before = bank.read_bytes()
    with pytest.raises(KeyError, match="no class named 'ring'"):
        shots(node, "add_shots", "ring", [[10, 10, 60, 60]])
    with pytest.raises(ValueError, match="outside"):
        shots(node, "add_shots", "star", [[0, 0, 900, 900]])
    assert bank.read_bytes() == before


def test_add_negatives_on_the_last_frame_is_saved(ckpt, tmp_path):
    from airdet.classes import read_header

    bank = tmp_path / "node.classes"
    node = DetectorNode(Detector.from_checkpoint(ckpt), bank, score_threshold=0.0)
    frames = scene_frames(2, seed=5)
    node.submit(frames[0], stamp=1, frame_id="cam")
    shots(node, "add_class", "star", [[10, 10, 60, 60]])
    node.submit(frames[1], stamp=2, frame_id="cam")
    assert shots(node, "add_negatives", "star", [[40, 40, 100, 100]]) == 1
    assert shots(node, "add_negatives", None, [[0, 0, 50, 50], [60, 10, 120, 70]]) == 2  # guards every class
    meta = read_header(bank)
    assert meta["negatives"] == [1] and meta["shared_negatives"] == 2
    before = bank.read_bytes()
    with pytest.raises(KeyError, match="no class named 'ring'"):
        shots(node, "add_negatives", "ring", [[10, 10, 60, 60]])
    assert bank.read_bytes() == before


def test_calibrate_on_the_frames_shots_were_boxed_on_is_saved_and_holds_each_class_to_its_rate(ckpt, tmp_path,
                                                                                                  monkeypatch):
    from airdet.classes.measures import covered
    from airdet.live import BankSaveError

    bank = tmp_path / "node.classes"
    node = DetectorNode(Detector.from_checkpoint(ckpt), bank, score_threshold=0.3)
    with pytest.raises(ValueError, match="no class registered"):
        node.live.calibrate()
    frames = scene_frames(3, seed=4)
    node.submit(frames[0])
    shots(node, "add_class", "star", [[10, 10, 60, 60], [20, 20, 90, 90]])  # two shots on one frame: one frame to calibrate on
    node.submit(frames[1])
    shots(node, "add_shots", "star", [[30, 30, 80, 80]])
    assert len(node.live.shot_frames) == 2
    before = bank.read_bytes()
    with pytest.raises(ValueError, match="rate"):
        node.live.calibrate(rate=0)

    def full(*_):
        raise BankSaveError("could not save the class bank: disk full")

    monkeypatch.setattr(node.live, "persist", full)
    with pytest.raises(BankSaveError):
        node.live.calibrate(rate=0.5)
    monkeypatch.undo()
    # refused or failed: the file, the class's calibration, the kept frames and the score mode as they were
    det = node.detector
    assert bank.read_bytes() == before and not det.calibrated_scores and det.calibration_background is None
    assert det.class_entries()[0].calibration is None

    node.submit(frames[2])  # the view: a frame holding none of the classes, all of it background
    report = node.live.calibrate(0.5, node.background(view=True))
    shifts, used = report.shifts, report.frames
    assert used == 3 and set(shifts) == {"star"} and det.calibrated_scores
    # the promise: at 0.5 false alarms per frame on 3 frames, at most ceil(1.5) = 2 boxes >= 0.3 outside the boxed
    # objects (one more for a tie)
    ignored = [np.array([[10, 10, 60, 60], [20, 20, 90, 90]]), np.array([[30, 30, 80, 80]]), np.zeros((0, 4))]
    alarms = sum(int((~covered(det.detect(f, score_threshold=0.3).boxes_xyxy.astype(np.float64), r)).sum())
                 for f, r in zip(frames, ignored))
    assert alarms <= 3
    again = DetectorNode(Detector.from_checkpoint(ckpt), bank, calibrated_scores=True)  # a restart keeps them
    assert again.detector.calibrated_scores
    assert again.detector.class_entries()[0].calibration == pytest.approx(shifts["star"])
    with pytest.raises(ValueError, match="nothing to calibrate on"):
        again.live.calibrate()  # no shot boxed in this run, no frame given


def test_a_frame_that_fails_costs_that_frame_and_the_node_goes_on(ckpt, tmp_path, monkeypatch):
    node = DetectorNode(Detector.from_checkpoint(ckpt), None, score_threshold=0.0)
    frames = scene_frames(2, seed=6)
    node.submit(frames[0], stamp=1)
    shots(node, "add_class", "star", [[10, 10, 60, 60]])
    real = node.detector.detect

    def once(*args, **kwargs):  # the engine refuses one frame (a 2 x 4000 frame has too few anchors, say)
        monkeypatch.setattr(node.detector, "detect", real)
        raise ValueError("query resized to 2x4000 has 0 anchors")

    monkeypatch.setattr(node.detector, "detect", once)
    node.submit(frames[0], stamp=2)
    assert node.step(timeout=0.01) is None
    d = node.diagnostics()
    assert d["failed"] == 1 and "0 anchors" in d["last_error"] and d["processed"] == 0
    node.submit(frames[1], stamp=3)
    p = node.step(timeout=0.01)
    assert p is not None and p.stamp == 3 and node.diagnostics()["processed"] == 1
