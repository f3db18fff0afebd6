import cv2
import numpy as np

from airdet.baselines import FeatureMatcher, TemplateMatcher


def textured(rng, h, w):
    base = rng.integers(0, 255, (h // 8 + 1, w // 8 + 1, 3), dtype=np.uint8)
    return cv2.resize(base, (w, h), interpolation=cv2.INTER_NEAREST)


def iou(a, b):
    x1, y1 = max(a[0], b[0]), max(a[1], b[1])
    x2, y2 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0, x2 - x1) * max(0, y2 - y1)
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def test_template_matcher_finds_a_pasted_object_at_another_scale():
    rng = np.random.default_rng(0)
    obj = textured(rng, 48, 64)
    support = np.full((200, 200, 3), 128, np.uint8)
    support[50:98, 60:124] = obj
    query = np.clip(rng.normal(128, 30, (240, 320, 3)), 0, 255).astype(np.uint8)
    big = cv2.resize(obj, (128, 96), interpolation=cv2.INTER_NEAREST)
    query[100:196, 150:278] = big
    m = TemplateMatcher()
    m.add_class("obj", [support], [[60, 50, 124, 98]])
    d = m.detect(query, score_threshold=0.3)
    assert len(d) > 0 and iou(d.boxes_xyxy[0], [150, 100, 278, 196]) > 0.7
    assert d.scores[0] > 0.8


def test_feature_matcher_recovers_a_warped_object():
    rng = np.random.default_rng(1)
    obj = cv2.GaussianBlur(textured(rng, 120, 160), (3, 3), 0)
    support = np.zeros((200, 240, 3), np.uint8)
    support[40:160, 40:200] = obj
    query = np.zeros((300, 400, 3), np.uint8)
    warped = cv2.resize(obj, (200, 150))
    query[60:210, 100:300] = warped
    m = FeatureMatcher()
    m.add_class("obj", [support], [[40, 40, 200, 160]])
    d = m.detect(query, score_threshold=0.1)
    assert len(d) > 0 and iou(d.boxes_xyxy[0], [100, 60, 300, 210]) > 0.7


def test_baselines_check_input_like_the_detector():
    import pytest

    m = TemplateMatcher()
    with pytest.raises(ValueError, match="outside"):
        m.add_class("x", [np.zeros((50, 50, 3), np.uint8)], [[0, 0, 60, 10]])
    with pytest.raises(RuntimeError, match="no class registered"):
        m.detect(np.zeros((50, 50, 3), np.uint8))
