"""Detection at more than one query scale (``airdet.query_scales``): the merge keeps an extra scale's small boxes
and drops its large ones, one object found at both scales is one detection, and a detector set to extra scales
detects what its runs at each scale merge to (classes, config and the ONNX engine alike)."""
import numpy as np
import pytest

from airdet import Detector
from airdet.pretrained import DEMO_SET
from airdet.query_scales import QueryScales, drop_parts, merge_scales, nms_per_class

from .conftest import build_tiny, tiny_config

QUERIES = sorted((DEMO_SET / "queries").glob("*.jpg"))


def run(boxes, scores, labels):
    return (np.asarray(boxes, np.float32).reshape(-1, 4), np.asarray(scores, np.float32),
            np.asarray(labels, np.int64))


def test_an_extra_scale_adds_small_boxes_only_and_one_object_stays_one_detection():
    qs = QueryScales(480, 800, (720,), max_box=32.0)  # a 640 x 480 image: the model's scale is the input's
    base = run([[10, 10, 200, 200]], [0.6], [0])
    extra = run([[12, 11, 199, 202],    # the same large object again: over max_box, dropped before the NMS
                 [300, 300, 320, 318],  # a small one only the larger scale found: kept
                 [301, 299, 321, 319],  # ... and its duplicate at a lower score: NMS
                 [300, 300, 320, 318]],  # the same place for another class: kept (per-class NMS)
                [0.9, 0.5, 0.4, 0.45], [0, 0, 0, 1])
    b, s, lb = merge_scales([base, extra], qs, 480, 640)
    assert s.tolist() == pytest.approx([0.6, 0.5, 0.45])
    assert lb.tolist() == [0, 0, 1]
    assert np.allclose(b[0], [10, 10, 200, 200])
    # max_box is measured at the model's scale: in an image half as large the same boxes are twice as big there
    b, s, _ = merge_scales([base, extra], qs, 240, 320)
    assert s.tolist() == pytest.approx([0.6])
    # without a limit the large box of the extra scale competes, and wins on score
    b, s, _ = merge_scales([base, extra], QueryScales(480, 800, (720,)), 480, 640)
    assert s[0] == pytest.approx(0.9) and 0.6 not in s.tolist()


def test_a_smaller_extra_scale_adds_large_boxes_only():
    qs = QueryScales(480, 800, (288,), min_box=128.0)  # the near pass: only objects that fill much of the frame
    base = run([[0, 0, 300, 200], [400, 300, 430, 330]], [0.5, 0.6], [0, 0])  # part of a large object, a small one
    extra = run([[0, 0, 600, 470],      # the whole large object: over min_box, kept and it wins on score
                 [401, 301, 431, 331],  # the small one again at the coarse scale: under min_box, dropped
                 [100, 380, 150, 430]],  # a small box only the coarse scale found: dropped too
                [0.9, 0.8, 0.7], [0, 0, 0])
    b, s, _ = merge_scales([base, extra], qs, 480, 640)
    assert s.tolist() == pytest.approx([0.9, 0.6, 0.5])
    assert np.allclose(b[0], [0, 0, 600, 470]) and np.allclose(b[1], [400, 300, 430, 330])
    # measured at the model's scale: a 200 px box is 200 px there in a 640 x 480 image and 100 px in one twice as
    # large, under min_box
    mid = run([[600, 600, 800, 800]], [0.9], [0])
    _, s, _ = merge_scales([base, mid], qs, 480, 640)
    assert s.tolist() == pytest.approx([0.9, 0.6, 0.5])
    _, s, _ = merge_scales([base, mid], qs, 960, 1280)
    assert s.tolist() == pytest.approx([0.6, 0.5])
    with pytest.raises(ValueError, match="min_box"):
        QueryScales(480, 800, (288,), min_box=-1)


def test_merge_caps_and_sorts_and_parts_go():
    qs = QueryScales(480, 800, (720,), part_suppression=0.8, max_detections=2)
    base = run([[0, 0, 100, 100], [10, 10, 40, 40]], [0.7, 0.6], [0, 0])  # the second is a part of the first
    extra = run([[200, 200, 260, 260]], [0.65], [0])
    b, s, lb = merge_scales([base, extra], qs, 480, 640)
    assert s.tolist() == pytest.approx([0.7, 0.65])
    assert np.allclose(b[1], [200, 200, 260, 260])
    keep = drop_parts(base[0], base[2], 0.8)
    assert keep.tolist() == [0]
    assert nms_per_class(*run([], [], [])[:2], np.zeros(0, np.int64), 0.5).tolist() == []


def test_bad_scales_are_refused():
    with pytest.raises(ValueError, match="positive"):
        QueryScales(480, 800, (0,))
    with pytest.raises(ValueError, match="max_box"):
        QueryScales(480, 800, (720,), max_box=-1)
    qs = QueryScales(480, 800, (720, 960))
    assert qs.sizes() == [(720, 1200), (960, 1600)]


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["torch", "onnxruntime"])
def test_a_detector_at_two_scales_detects_the_merge_of_its_runs(two, engine):
    if engine == "onnxruntime":
        pytest.importorskip("onnxruntime", reason="onnxruntime not installed: pip install 'airdet[onnx]' (make test "
                                                  "installs it)")
    det = Detector(two.model, two.config, engine=engine)
    det.replace_classes(two.class_entries())
    image = QUERIES[3]
    one = det.detect(image, 0.05)
    det.set_query_scales([720], 96)
    both = det.detect(image, 0.05)
    from airdet.images import load_image

    arr = load_image(image)
    protos = det.detection_set().prototypes
    runs = [det._run_at([arr], protos, 0.05, None)[0], det._run_at([arr], protos, 0.05, (720, 1200))[0]]
    b, s, lb = merge_scales(runs, det.query_scales, *arr.shape[:2])
    assert np.allclose(both.scores, s, atol=1e-6) and np.array_equal(both.labels, lb)
    assert np.allclose(both.boxes_xyxy, b, atol=1e-3)
    assert np.allclose(runs[0][1], one.scores, atol=1e-6)  # the model's scale is what one scale detects
    det.set_query_scales()
    again = det.detect(image, 0.05)
    assert np.allclose(again.scores, one.scores, atol=1e-6)


def test_the_config_sets_the_extra_scales():
    cfg = tiny_config(extra=["model.input.extra_test_sizes=[192]", "model.input.extra_test_max_box=48",
                             "model.input.extra_test_min_box=4", "model.head.part_suppression=0.8"])
    det = Detector(build_tiny(extra=["model.input.extra_test_sizes=[192]"]).eval(), cfg)
    qs = det.query_scales
    assert (qs.min_size, qs.max_size, qs.extra, qs.max_box, qs.min_box, qs.part_suppression) == (
        128, 192, (192,), 48.0, 4.0, 0.8)
    assert qs.sizes() == [(192, 288)]
    rng = np.random.default_rng(0)
    det.add_class("thing", [rng.integers(0, 255, (96, 96, 3), dtype=np.uint8)], [[20, 20, 70, 70]])
    d = det.detect(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), 0.0)
    assert len(d.scores) <= qs.max_detections and np.all(np.diff(d.scores) <= 1e-6)
    with pytest.raises(ValueError):
        tiny_config(extra=["model.input.extra_test_sizes=[0]"])
