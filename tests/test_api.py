import threading

import numpy as np
import pytest
import torch
from PIL import Image
from safetensors import safe_open

from airdet import Detections, Detector
from airdet.classes import ClassBankError
from airdet.images import load_image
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
    query = img(rng)
    d = det.detect(query, score_threshold=0.0)
    assert isinstance(d, Detections)
    assert d.boxes_xyxy.shape == (len(d), 4) and d.boxes_xyxy.dtype == np.float32
    assert d.class_names == ["helmet", "drill"] and set(d.names) <= {"helmet", "drill"}
    assert (d.scores >= 0).all() and np.all(np.diff(d.scores) <= 0)
    # A threshold keeps exactly the detections at or above it, nothing else changes (the head cuts at the same
    # threshold before NMS, which cannot alter what lies above it).
    mid = float(np.median(d.scores))
    cut = det.detect(query, score_threshold=mid)
    keep = d.scores >= mid
    assert 0 < len(cut) < len(d)
    np.testing.assert_allclose(cut.scores, d.scores[keep], atol=1e-6)
    np.testing.assert_allclose(cut.boxes_xyxy, d.boxes_xyxy[keep], atol=1e-4)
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
    assert det.classes == ["mixed"] and det.class_entries()[0].shots == 6
    # each form is converted to the RGB uint8 image it stands for, so it detects exactly what that image does
    as_rgb = {"gray": np.repeat(gray[..., None], 3, axis=2), "rgba": rgba[..., :3],
              "deep": (deep.astype(np.float64) * 255 / 65535).round().astype(np.uint8)}
    for q, want in ((gray, as_rgb["gray"]), (rgba, as_rgb["rgba"]), (Image.fromarray(rgba), as_rgb["rgba"]),
                    (deep, None), (str(tmp_path / "g.jpg"), np.asarray(Image.open(tmp_path / "g.jpg").convert("RGB")))):
        got = load_image(q)
        assert got.dtype == np.uint8 and got.shape == (120, 160, 3)
        if want is None:  # 16-bit: rescaled to the full 8-bit range, within rounding
            assert np.abs(got.astype(int) - as_rgb["deep"].astype(int)).max() <= 1
            continue
        assert np.array_equal(got, want)
        a, b = det.detect(q, score_threshold=0.0), det.detect(want, score_threshold=0.0)
        assert isinstance(a, Detections) and np.array_equal(a.boxes_xyxy, b.boxes_xyxy)


def test_single_image_and_box_shorthand(det, rng):
    image = img(rng)
    det.add_class("one", image, [10, 10, 50, 60])
    det.add_class("listed", [image], [[10, 10, 50, 60]])
    one, listed = det.class_entries()
    assert det.classes == ["one", "listed"] and one.shots == 1 and len(one.supports.crops) == 1
    assert torch.equal(one.prototype.roi, listed.prototype.roi)  # the shorthand is the one-shot list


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


def test_detect_torch_checks_its_inputs(det, rng):
    det.add_class("a", [img(rng)], [[5, 5, 50, 50]])
    batch = torch.rand(2, 3, 96, 128)
    out = det.detect_torch(batch, score_threshold=0.0)
    assert len(out) == 2 and all(len(d) > 0 for d in out)
    # A batch tensor, a list of its images, and each image alone give the same detections (same size: no padding).
    as_list = det.detect_torch([batch[0], batch[1]], score_threshold=0.0)
    alone = det.detect_torch([batch[1]], score_threshold=0.0)[0]
    for a, b in ((out[0], as_list[0]), (out[1], as_list[1]), (out[1], alone)):
        np.testing.assert_allclose(a.scores, b.scores, atol=1e-5)
    assert len(det.detect_torch([batch[0], torch.rand(3, 80, 60)])) == 2  # sizes may differ within a list
    assert det.detect_torch([]) == [] and det.detect_batch([]) == []
    for bad, match in [(torch.rand(3, 96, 128), r"\[B, 3, H, W\] tensor"), ([torch.rand(1, 50, 50)], "images\\[0\\]"),
                       ([torch.zeros(3, 50, 50, dtype=torch.uint8)], "divide uint8 by 255"), (None, "NoneType"),
                       ([np.zeros((3, 50, 50))], "ndarray")]:
        with pytest.raises(ValueError, match=match):
            det.detect_torch(bad)
    for t in (-1, 2, float("nan"), "high"):
        with pytest.raises(ValueError, match=r"score_threshold must be a number in \[0, 1\]"):
            det.detect_torch(batch, score_threshold=t)
    with pytest.raises(ValueError, match="list of images"):
        det.detect_batch(None)


def test_score_threshold_zero_is_not_cut_by_the_head(rng):
    """detect(score_threshold=0) returns detections below the head's configured default (0.05)."""
    det = Detector(build_tiny(extra=["model.head.score_threshold=0.6"]), tiny_config())
    det.add_class("a", [img(rng)], [[5, 5, 50, 50]])
    everything = det.detect(img(rng), score_threshold=0.0)
    assert len(everything) > 0 and everything.scores.min() < 0.6


def test_add_class_with_no_list_is_a_clear_error(det, rng):
    with pytest.raises(ValueError, match="images must be a list"):
        det.add_class("a", None, [[0, 0, 5, 5]])
    with pytest.raises(ValueError, match="boxes must be a list"):
        det.add_class("a", [img(rng)], None)
    assert det.classes == []


def test_from_preset_and_build_model_agree():
    from airdet import build_model
    from airdet.config import load_config

    a = Detector.from_preset("arpn_lite0", overrides=["model.backbone.weights=null"])
    assert a.config.name == "arpn_lite0" and not a.config.model.scs
    cfg = load_config("arpn_lite0", ["model.backbone.weights=null"])
    for source in (cfg, cfg.model):
        b = build_model(source)
        shapes = {k: v.shape for k, v in b.state_dict().items()}
        assert shapes == {k: v.shape for k, v in a.model.state_dict().items()}
    with pytest.raises(FileNotFoundError, match="no config file or preset"):
        Detector.from_preset("no_such_preset")


def test_draw_detections_draws_only_above_the_threshold():
    from airdet.visualize import PALETTE, draw_detections

    image = np.zeros((60, 80, 3), np.uint8)
    dets = Detections(np.array([[10, 20, 40, 50], [50, 5, 70, 30]], np.float32), np.array([0.9, 0.2], np.float32),
                      np.array([0, 1]), ["a", "b"])
    drawn = np.asarray(draw_detections(image, dets, score_threshold=0.5))
    assert drawn.shape == image.shape
    assert tuple(drawn[35, 10]) == PALETTE[0]  # the left edge of the kept box, in class 0's colour
    assert not drawn[15:30, 55:70].any()  # the 0.2 box (class 1) is not drawn
    everything = np.asarray(draw_detections(image, dets))
    assert tuple(everything[20, 50]) == PALETTE[1]


def test_32_bit_integer_images_outside_16_bit_are_refused(det, rng):
    negative = Image.fromarray(np.full((120, 160), -5, np.int32), mode="I")
    with pytest.raises(ValueError, match=r"values in \[0, 65535\]"):
        det.add_class("a", [negative], [[0, 0, 50, 50]])
    ok = Image.fromarray(rng.integers(0, 65535, (120, 160)).astype(np.int32), mode="I")
    det.add_class("a", [ok], [[0, 0, 50, 50]])
    assert det.classes == ["a"]


@pytest.mark.parametrize("name,message", [
    ("a\x00b", "control or unprintable"), ("line\nbreak", "control or unprintable"),
    ("\x1b[31mred", "control or unprintable"), ("bad\udcff", "control or unprintable"),
    ("x" * 201, "at most 200"), (" padded ", "white space"), ("", "non-empty"),
])
def test_class_names_follow_one_rule(det, rng, name, message):
    with pytest.raises(ValueError, match=message):
        det.add_class(name, [img(rng)], [[0, 0, 30, 30]])
    assert det.classes == []


def test_a_box_nested_one_level_too_deep_is_refused(det, rng):
    with pytest.raises(ValueError, match="must be 4 finite numbers"):
        det.add_class("deep", [img(rng)], [[[[0, 0, 30, 30]]]])


def test_appending_shots_equals_registering_them_all_at_once(det, rng):
    ims = [img(rng) for _ in range(5)]
    boxes = [[10, 12, 90, 100], [20, 20, 120, 110], [5, 30, 70, 115], [40, 10, 150, 90], [0, 0, 60, 60]]
    det.add_class("appended", ims[:2], boxes[:2])
    assert det.add_shots("appended", ims[2:], boxes[2:]) == 5
    det.add_class("at once", ims, boxes)
    a, b = det.class_entries()
    assert a.shots == b.shots == 5
    assert torch.equal(a.prototype.roi, b.prototype.roi)
    assert all(torch.equal(a.prototype.rpn_kernels[k], b.prototype.rpn_kernels[k]) for k in a.prototype.rpn_kernels)
    assert np.array_equal(a.supports.crops, b.supports.crops)


def test_a_full_class_drops_its_most_redundant_old_shot_and_keeps_the_new(det, rng):
    from airdet.classes.shots import shots_to_keep

    # shot 1 is a near-copy of shot 0 and leans towards the new shot 3: the most like the others, it goes first;
    # then shots 0 and 2 are alike to nothing (a tie: the earlier goes); the new shot always stays
    k = torch.tensor([[1.0, 0, 0], [1, 0, 0.05], [0, 1, 0], [0, 0, 1]])
    assert shots_to_keep(k, num_old=3, max_shots=3).tolist() == [0, 2, 3]
    assert shots_to_keep(k, num_old=3, max_shots=2).tolist() == [2, 3]
    assert shots_to_keep(k, num_old=3, max_shots=1).tolist() == [3]
    ims = [img(rng) for _ in range(4)]
    det.add_class("c", ims[:3], [[10, 10, 80, 80]] * 3)
    before = det.class_entries()[0]
    assert det.add_shots("c", ims[3:], [[20, 20, 100, 100]], max_shots=3) == 3
    after = det.class_entries()[0]
    assert after.shots == 3 and len(after.supports.crops) == 3
    # the new shot is kept, as the last crop
    det.add_class("new", ims[3:], [[20, 20, 100, 100]])
    assert np.array_equal(after.supports.crops[-1], det.class_entries()[-1].supports.crops[0])
    with pytest.raises(ValueError, match="2 new shots but max_shots is 1"):
        det.add_shots("c", ims[:2], [[10, 10, 80, 80]] * 2, max_shots=1)
    with pytest.raises(KeyError, match="no class named 'nope'"):
        det.add_shots("nope", ims[:1], [[10, 10, 80, 80]])
    with pytest.raises(ValueError, match="support 0"):  # a bad box: the class is unchanged
        det.add_shots("c", ims[:1], [[10, 10, 500, 80]])
    assert det.class_entries()[0].shots == 3 and before.shots == 3


def test_captions_stay_inside_the_image_and_off_each_other():
    from airdet.visualize import PALETTE, draw_detections

    image = np.zeros((100, 120, 3), np.uint8)
    # two classes on one box at the top-right corner: both captions would go above it, off the image, one on the other
    dets = Detections(np.array([[90, 0, 120, 40], [90, 0, 120, 40]], np.float32), np.array([0.9, 0.8], np.float32),
                      np.array([0, 1]), ["first", "second"])
    drawn = np.asarray(draw_detections(image, dets))
    rows = {c: np.nonzero((drawn == PALETTE[c]).all(axis=2).sum(axis=1) > 20)[0] for c in (0, 1)}
    # each caption's fill is a band of its colour, wider than the box line, inside the image and apart
    assert len(rows[0]) and len(rows[1])
    assert set(rows[0]).isdisjoint(rows[1])
    cols = np.nonzero((drawn == PALETTE[1]).all(axis=2).any(axis=0))[0]
    assert cols.max() < 120 and cols.min() < 90  # pulled left to fit, not cut at the right edge
