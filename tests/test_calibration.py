"""Calibrated scores (``calibrate``): deterministic, stored in the bank, monotone within a class (the ranking and so
COCO AP cannot change), the model's own scores kept, and a class with one shot left uncalibrated."""
import json

import numpy as np
import pytest

from airdet import Detector
from airdet.classes.coco import coco_shots
from airdet.classes import read_header
from airdet.pretrained import DEMO_SET

QUERIES = sorted((DEMO_SET / "queries").glob("*.jpg"))


def demo_queries_by_class(det):
    """The demo queries' ground truth, and the ids of the images that show one of ``det``'s classes."""
    gt = json.loads((DEMO_SET / "queries" / "instances.json").read_text())
    mine = {c["id"] for c in gt["categories"] if c["name"] in det.classes}
    return gt, {a["image_id"] for a in gt["annotations"] if a["category_id"] in mine}


@pytest.mark.slow
def test_calibration_is_deterministic_stored_and_monotone_within_a_class(two, tmp_path):
    det = Detector(two.model, two.config)
    det.replace_classes(two.class_entries())
    raw = det.detect(QUERIES[8], 0.05)
    shifts = det.calibrate()
    assert all(isinstance(v, float) and np.isfinite(v) for v in shifts.values())
    assert det.calibrate() == shifts  # deterministic
    det.save_classes(tmp_path / "c.classes")
    assert read_header(tmp_path / "c.classes")["calibration"] == [shifts[n] for n in det.classes]
    other = Detector(det.model, det.config)
    other.load_classes(tmp_path / "c.classes")
    assert [e.calibration for e in other.class_entries()] == [shifts[n] for n in det.classes]
    other.calibrated_scores = True
    other.apply_overrides(["model.head.rival_factor=1"])  # calibration alone (the rival rule moves contested scores)
    cal = other.detect(QUERIES[8], 0.05)
    assert cal.raw_scores is not None and raw.raw_scores is None
    for c in range(len(det.classes)):
        mine = cal.labels == c
        # the same boxes of the class, in the same order: calibration only moves scores, monotonically
        r = np.sort(cal.raw_scores[mine])[::-1]
        assert np.all(np.diff(cal.scores[mine][np.argsort(-cal.raw_scores[mine])]) <= 1e-6)
        expect = 1 / (1 + np.exp(-(np.log(r / (1 - r)) - shifts[det.classes[c]])))
        assert np.allclose(np.sort(cal.scores[mine])[::-1], expect, atol=1e-4)
    assert np.all(cal.scores >= 0.05) and np.all(np.diff(cal.scores) <= 1e-6)  # thresholded and sorted again


def test_a_class_with_one_shot_stays_uncalibrated(two):
    det = Detector(two.model, two.config)
    name, images, boxes = coco_shots(DEMO_SET / "supports" / "instances.json", DEMO_SET / "supports", 3)[2]
    det.add_class(name, images[:1], boxes[:1])
    assert det.calibrate() == {name: None}
    det.calibrated_scores = True
    d = det.detect(QUERIES[0], 0.3)
    assert np.allclose(d.scores, d.raw_scores)  # shift 0


@pytest.mark.slow
def test_background_calibration_holds_each_class_to_the_same_false_alarms_on_object_free_frames(two):
    det = Detector(two.model, two.config)
    det.replace_classes(two.class_entries())
    # frames holding none of the two classes: the demo queries that show neither (their ground truth says so)
    gt, busy = demo_queries_by_class(det)
    frames = [DEMO_SET / "queries" / im["file_name"] for im in gt["images"] if im["id"] not in busy][:6]
    assert len(frames) >= 4
    shifts = det.calibrate(background=frames, rate=0.5)
    assert all(v is not None and v >= 0 for v in shifts.values())
    assert det.calibrate() == shifts  # the frames are kept: a later call (or a changed class) uses them again
    alarms = lambda: {n: sum(int(np.sum(np.asarray(det.detect(f, 0.3).names) == n)) for f in frames)  # noqa: E731
                      for n in det.classes}
    raw = alarms()
    det.calibrated_scores = True
    cal = alarms()
    assert sum(cal.values()) < sum(raw.values())
    k = int(np.ceil(0.5 * len(frames)))
    for name in det.classes:
        if shifts[name] > 0.5:  # a class that was noisy there (its k-th score well above 0.3: at least k alarms)
            # is brought to k false alarms at 0.3 (a tie: one more), never more than it raised
            assert raw[name] >= k and cal[name] <= min(k + 1, raw[name])
    with pytest.raises(ValueError, match="at least one frame"):
        det.calibrate(background=[])
    assert det.calibrate() == shifts  # a refused call changes nothing


@pytest.mark.slow
def test_frames_that_show_the_classes_calibrate_with_their_objects_left_out(two):
    det = Detector(two.model, two.config)
    det.replace_classes(two.class_entries())
    # frames of the place that do show the classes (the operator's own frames): their boxes are no false alarms
    gt, busy = demo_queries_by_class(det)
    boxes: dict[int, list] = {}
    for a in gt["annotations"]:
        x, y, w, h = a["bbox"]
        boxes.setdefault(a["image_id"], []).append([x, y, x + w, y + h])
    shown = [im for im in gt["images"] if im["id"] in busy][:4]
    assert len(shown) >= 2
    frames = [DEMO_SET / "queries" / im["file_name"] for im in shown]
    objects = [boxes[im["id"]] for im in shown]
    counted = det.calibrate(background=frames, rate=0.25)
    left_out = det.calibrate(background=frames, rate=0.25, ignore=objects)
    # the classes' own objects score high there: counted as false alarms they raise a class's shift
    assert all(left_out[n] <= counted[n] + 1e-9 for n in det.classes)
    assert any(left_out[n] < counted[n] - 0.5 for n in det.classes)
    assert det.calibrate() == left_out  # the frames and their boxes are kept together
    with pytest.raises(ValueError, match="one list of boxes per background frame"):
        det.calibrate(background=frames, ignore=objects[:-1])
    with pytest.raises(ValueError, match="frame 0, box 0.*outside"):
        det.calibrate(background=frames, ignore=[[[0, 0, 5000, 10]]] + objects[1:])
    with pytest.raises(ValueError, match="background"):
        det.calibrate(ignore=objects)
    assert det.calibrate() == left_out  # refused calls change nothing


def test_shot_frames_gather_a_frames_boxes_keep_the_newest_and_shrink_large_frames():
    from airdet.live import ShotFrames

    rng = np.random.default_rng(0)
    a, b, c = (rng.integers(0, 255, (120, 160, 3), dtype=np.uint8) for _ in range(3))
    kept = ShotFrames(max_frames=2)
    kept.record([a, a.copy()], [[1, 2, 30, 40], [5, 5, 50, 50]])  # the same pixels twice: one frame, two boxes
    kept.record([a], [[1, 2, 30, 40]])  # a box given again is not doubled
    assert len(kept) == 1 and kept.frames()[1] == [[[1, 2, 30, 40], [5, 5, 50, 50]]]
    a[:] = 0  # the caller's buffer reused: the kept frame is a copy
    assert kept.frames()[0][0].any()
    kept.record([b, c], [[0, 0, 10, 10], [0, 0, 20, 20]])
    frames, boxes = kept.frames()
    assert len(kept) == 2 and boxes == [[[0, 0, 10, 10]], [[0, 0, 20, 20]]]  # the oldest went first
    np.testing.assert_array_equal(frames[1], c)
    big = ShotFrames(short_side=60)
    big.record([rng.integers(0, 255, (120, 200, 3), dtype=np.uint8)], [[10, 20, 100, 110]])
    (frame,), ((box,),) = big.frames()
    assert frame.shape == (60, 100, 3) and box == [5, 10, 50, 55]  # the box follows the frame's scale
    with pytest.raises(ValueError, match="at least 1"):
        ShotFrames(max_frames=0)
