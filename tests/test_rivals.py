"""Rival classes: a detection contested by a higher-scoring detection of another class keeps a share of its score,
on every engine, after calibration; a run-time key like the query scales."""
from __future__ import annotations

import numpy as np
import pytest

from airdet.classes.rivals import contested, rival_scores
from airdet.config import ConfigError
from airdet.query_scales import QueryScales, runtime_scales

BOXES = np.array([[0, 0, 100, 100], [2, 2, 100, 100], [0, 0, 100, 100], [200, 200, 260, 260], [0, 0, 40, 40]],
                 np.float32)


def test_only_a_lower_detection_of_another_class_on_the_same_object_is_contested():
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.5], np.float32)
    labels = np.array([0, 1, 0, 1, 1])
    # 1: class 1 under class 0's 0.9 on the same box; 2: class 0 under class 1's 0.8; 3: elsewhere; 4: a part
    assert contested(BOXES, scores, labels, 0.5).tolist() == [False, True, True, False, False]
    out = rival_scores(BOXES, scores, labels, 0.5, 0.5)
    assert out.tolist() == pytest.approx([0.9, 0.4, 0.35, 0.6, 0.5]) and out.dtype == np.float32
    assert rival_scores(BOXES, scores, labels, 1.0, 0.5) is scores  # 1: off
    same = np.zeros(5, np.int64)  # one class: its NMS's business, not a rival's
    assert not contested(BOXES, scores, same, 0.5).any()
    # a tie: the later one is the lower; a single detection has no rival
    assert contested(BOXES[:2], np.array([0.5, 0.5], np.float32), np.array([0, 1]), 0.5).tolist() == [False, True]
    assert contested(BOXES[:1], scores[:1], labels[:1], 0.5).tolist() == [False]


def test_the_rule_is_a_run_time_key_checked_by_the_schema():
    qs = QueryScales(480, 640)
    assert (qs.rival_factor, qs.rival_iou) == (1.0, 0.5)
    qs = runtime_scales(["model.head.rival_factor=0.7", "model.head.rival_iou=0.6"], qs)
    assert (qs.rival_factor, qs.rival_iou, qs.extra) == (0.7, 0.6, ())
    with pytest.raises(ConfigError):
        runtime_scales(["model.head.rival_factor=1.5"], qs)
    with pytest.raises(ValueError, match="rival_factor"):
        QueryScales(480, 640, rival_factor=-0.1)


def test_a_detector_applies_it_after_calibration_and_the_torch_free_runtime_follows_its_export(two, tmp_path):
    pytest.importorskip("onnxruntime")
    from airdet.api import Detector
    from airdet.pretrained import DEMO_SET
    from airdet.runtime.onnx_detector import OnnxDetector
    from airdet.runtime.onnx_engine import export_onnx

    image = sorted((DEMO_SET / "queries").glob("*.jpg"))[1]  # two of its detections are contested
    det = Detector(two.model, two.config)
    det.replace_classes(two.class_entries())
    for calibrated in (False, True):  # calibrated: the reported scores compete, each class's margin over its level
        det.set_calibrated_scores(calibrated)
        det.apply_overrides(["model.head.rival_factor=1"])
        off = det.detect(image, 0.05)
        det.apply_overrides(["model.head.rival_factor=0.5"])
        on = det.detect(image, 0.05)
        hit = contested(off.boxes_xyxy, off.scores, off.labels, 0.5)
        assert hit.any(), "the demo scene needs two classes on one object for this test"
        want = np.where(hit, off.scores * 0.5, off.scores)
        assert on.scores.tolist() == pytest.approx(sorted(want[want >= 0.05].tolist(), reverse=True))
        assert (on.raw_scores is not None) == calibrated
        if not calibrated:
            plain = on
    # an export records the model's rule; the runtime without torch applies it as the torch detector does
    two.model.roi_heads.rival_factor = 0.5
    try:
        export_onnx(two.model, tmp_path / "g", support_crop=(det.support_size, det.support_context))
    finally:
        two.model.roi_heads.rival_factor = float(two.config.model.head.rival_factor)
    free = OnnxDetector.from_onnx(tmp_path / "g")
    assert (free.query_scales.rival_factor, free.query_scales.rival_iou) == (0.5, 0.5)
    free.replace_classes(two.class_entries())
    got = free.detect(image, 0.05)
    assert not free.calibrated_scores and len(got) == len(plain)
    assert got.scores.tolist() == pytest.approx(plain.scores.tolist(), abs=2e-3)
