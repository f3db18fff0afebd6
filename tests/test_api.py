import threading

import numpy as np
import pytest
import torch
from PIL import Image
from safetensors import safe_open

from airdet import Detections, Detector
from airdet.class_bank import ClassBankError
from tests.conftest import build_tiny, tiny_config


@pytest.fixture
def det():
    return Detector(build_tiny(), tiny_config())


def bank_contents(path):
    with safe_open(str(path), framework="pt") as f:
        return f.metadata(), {k: f.get_tensor(k) for k in f.keys()}


def same_bank(a, b):
    (ma, ta), (mb, tb) = bank_contents(a), bank_contents(b)
    return ma == mb and ta.keys() == tb.keys() and all(torch.equal(ta[k], tb[k]) for k in ta)


def img(rng, h=120, w=160):
    return rng.integers(0, 255, (h, w, 3), dtype=np.uint8)


def test_add_detect_remove(det, rng):
    det.add_class("helmet", images=[img(rng), img(rng)], boxes=[[10, 10, 60, 70], [20, 30, 100, 110]])
    det.add_class("drill", images=[img(rng)], boxes=[[0, 0, 160, 120]])
    assert det.classes == ["helmet", "drill"]
    d = det.detect(img(rng), score_threshold=0.0)
    assert isinstance(d, Detections)
    assert d.boxes_xyxy.shape == (len(d), 4) and d.boxes_xyxy.dtype == np.float32
    assert d.class_names == ["helmet", "drill"] and set(d.names) <= {"helmet", "drill"}
    assert (d.scores >= 0).all() and np.all(np.diff(d.scores) <= 0)
    high = det.detect(img(rng), score_threshold=0.99)
    assert (high.scores >= 0.99).all()
    det.remove_class("helmet")
    assert det.classes == ["drill"]
    with pytest.raises(KeyError, match="no class named 'helmet'"):
        det.remove_class("helmet")


def test_detect_never_changes_the_bank(det, rng, tmp_path):
    det.add_class("a", [img(rng)], [[5, 5, 50, 50]])
    det.save_classes(tmp_path / "before.classes")
    det.detect(img(rng))
    det.detect_batch([img(rng), img(rng, 90, 70)])
    det.save_classes(tmp_path / "after.classes")
    assert same_bank(tmp_path / "before.classes", tmp_path / "after.classes")


@pytest.mark.parametrize("images, boxes, match", [
    ([], [], "support list is empty"),
    (["IMG"], [[0, 0, 0, 10]], "zero area"),
    (["IMG"], [[10, 10, 5, 50]], "zero area"),
    (["IMG"], [[-5, 0, 50, 50]], "outside the 160x120 image"),
    (["IMG"], [[0, 0, 161, 50]], "outside"),
    (["IMG"], [[0, 0, 50]], "4 finite numbers"),
    (["IMG"], [[0, 0, float("nan"), 50]], "4 finite numbers"),
    (["IMG", "IMG"], [[0, 0, 50, 50]], "2 images but 1 boxes"),
])
def test_bad_supports_raise_and_leave_bank_unchanged(det, rng, images, boxes, match):
    det.add_class("keep", [img(rng)], [[1, 1, 40, 40]])
    images = [img(rng) if i == "IMG" else i for i in images]
    with pytest.raises(ValueError, match=match):
        det.add_class("new", images, boxes)
    assert det.classes == ["keep"]


def test_undecodable_and_missing_images(det, rng, tmp_path):
    bad = tmp_path / "not_an_image.jpg"
    bad.write_bytes(b"this is not a jpeg")
    with pytest.raises(ValueError, match="cannot decode"):
        det.add_class("x", [str(bad)], [[0, 0, 10, 10]])
    with pytest.raises(FileNotFoundError, match="no such file"):
        det.add_class("x", [tmp_path / "missing.png"], [[0, 0, 10, 10]])
    with pytest.raises(TypeError, match="expected a path"):
        det.add_class("x", [12345], [[0, 0, 10, 10]])
    assert det.classes == []


def test_duplicate_name_and_replace(det, rng, tmp_path):
    det.add_class("cup", [img(rng)], [[0, 0, 30, 30]])
    det.save_classes(tmp_path / "one.classes")
    with pytest.raises(ValueError, match="already registered"):
        det.add_class("cup", [img(rng)], [[0, 0, 30, 30]])
    det.add_class("cup", [img(rng), img(rng)], [[0, 0, 30, 30], [5, 5, 90, 90]], replace=True)
    assert det.classes == ["cup"]
    det.save_classes(tmp_path / "two.classes")
    assert not same_bank(tmp_path / "one.classes", tmp_path / "two.classes")
    with pytest.raises(ValueError, match="non-empty string"):
        det.add_class("", [img(rng)], [[0, 0, 30, 30]])


def test_detect_without_classes(det, rng):
    with pytest.raises(RuntimeError, match="no class registered"):
        det.detect(img(rng))


def test_gray_rgba_16bit_pil_and_paths_are_converted(det, rng, tmp_path):
    gray = rng.integers(0, 255, (120, 160), dtype=np.uint8)
    rgba = rng.integers(0, 255, (120, 160, 4), dtype=np.uint8)
    deep = rng.integers(0, 65535, (120, 160, 3), dtype=np.uint16)
    Image.fromarray(img(rng)).save(tmp_path / "a.png")
    Image.fromarray(gray).save(tmp_path / "g.jpg")
    pil16 = Image.fromarray(rng.integers(0, 65535, (120, 160), dtype=np.uint16))
    det.add_class("mixed", [gray, rgba, deep, str(tmp_path / "a.png"), tmp_path / "g.jpg", pil16],
                  [[0, 0, 50, 50]] * 6)
    assert det.classes == ["mixed"]
    for q in (gray, rgba, deep, Image.fromarray(rgba), str(tmp_path / "g.jpg")):
        assert isinstance(det.detect(q, score_threshold=0.0), Detections)


def test_single_image_and_box_shorthand(det, rng):
    det.add_class("one", img(rng), [10, 10, 50, 60])
    assert det.classes == ["one"]


def test_class_bank_round_trip(det, rng, tmp_path):
    det.add_class("a", [img(rng)], [[0, 0, 40, 40]])
    det.add_class("b", [img(rng), img(rng)], [[10, 10, 90, 90], [0, 0, 160, 120]])
    q = img(rng)
    before = det.detect(q, score_threshold=0.0)
    path = tmp_path / "site.classes"
    det.save_classes(path)
    fresh = Detector(det.model, det.config)
    fresh.load_classes(path)
    assert fresh.classes == ["a", "b"]
    after = fresh.detect(q, score_threshold=0.0)
    np.testing.assert_allclose(after.boxes_xyxy, before.boxes_xyxy, atol=1e-4)
    np.testing.assert_allclose(after.scores, before.scores, atol=1e-6)
    # merge keeps what is registered and adds the file's classes
    fresh.remove_class("a")
    fresh.add_class("c", [img(rng)], [[0, 0, 30, 30]])
    fresh.load_classes(path, merge=True)
    assert sorted(fresh.classes) == ["a", "b", "c"]


def test_class_bank_from_other_model_or_corrupt_is_refused(det, rng, tmp_path):
    det.add_class("a", [img(rng)], [[0, 0, 40, 40]])
    path = tmp_path / "site.classes"
    det.save_classes(path)
    other = Detector(build_tiny(seed=1), tiny_config())
    other.add_class("mine", [img(rng)], [[0, 0, 40, 40]])
    with pytest.raises(ClassBankError, match="different model"):
        other.load_classes(path)
    assert other.classes == ["mine"]
    path.write_bytes(path.read_bytes()[:50])
    with pytest.raises(ClassBankError, match="not a readable class-bank"):
        det.load_classes(path)
    assert det.classes == ["a"]
    with pytest.raises(ValueError, match="nothing to save"):
        Detector(det.model, det.config).save_classes(tmp_path / "empty.classes")


def test_concurrent_bank_changes_and_detection(det, rng):
    images = [img(rng) for _ in range(4)]
    det.add_class("base", [images[0]], [[0, 0, 50, 50]])
    errors = []

    def writer(i):
        try:
            det.add_class(f"c{i}", [images[i % 4]], [[0, 0, 40 + i, 40 + i]])
            if i % 2:
                det.remove_class(f"c{i}")
        except Exception as e:  # noqa: BLE001 - collected and asserted below
            errors.append(e)

    def reader():
        try:
            for _ in range(3):
                d = det.detect(images[1], score_threshold=0.0)
                assert set(d.names) <= set(d.class_names)
        except Exception as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(6)] + [
        threading.Thread(target=reader) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert sorted(det.classes) == ["base", "c0", "c2", "c4"]
