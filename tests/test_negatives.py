"""Negatives (``add_negatives``): the suppression rule on its own, a marked false positive gone from the shipped
model's detections and the rest kept, a class's own shot refused, the newest kept, and banks of both formats."""
import json

import numpy as np
import pytest

from airdet import Detector
from airdet.classes.coco import coco_shots
from airdet.classes import ClassBankError, Negatives, read_header
from airdet.defaults import NEGATIVE_MAX_OFFSET, NEGATIVE_MAX_SATURATED_OFFSET
from airdet.pretrained import DEMO_SET
from airdet.classes.negatives import negative_offset, suppress_by_negatives
from airdet.classes.shots import support_shots

QUERIES = sorted((DEMO_SET / "queries").glob("*.jpg"))


def test_the_rule_drops_a_detection_only_for_an_overlapping_negative_of_its_class_scoring_nearly_as_high():
    boxes = np.array([[0, 0, 10, 10], [20, 20, 30, 30], [40, 40, 50, 50], [60, 60, 70, 70], [80, 80, 90, 90],
                      # the negatives' own detections (labels 2, 3, 4 = negatives 0, 1, 2)
                      [0, 0, 10, 11], [20, 20, 30, 31], [40, 40, 50, 51], [60, 60, 66, 66], [80, 80, 90, 91]],
                     np.float32)
    scores = np.array([0.5, 0.5, 0.5, 0.5, 0.9, 0.6, 0.6, 0.6, 0.9, 0.6], np.float32)
    labels = np.array([0, 1, 0, 0, 0, 2, 2, 4, 2, 2])
    guards = np.array([0, 1, -1])  # negative 0 guards class 0, negative 1 class 1, negative 2 every class
    keep = suppress_by_negatives(boxes, scores, labels, num_classes=2, guards=guards, margin=1.0)
    # 0: beaten by negative 0 (its class); 1: negative 0 guards class 0 only, kept; 2: beaten by the shared one;
    # 3: the negative's box overlaps it at IoU 0.36 < 0.5, kept; 4: the negative's logit is 1.8 below, kept
    assert keep.tolist() == [False, True, False, True, True] + [False] * 5
    no_negatives = suppress_by_negatives(boxes[:5], scores[:5], labels[:5], 2, np.zeros(0, np.int64))
    assert no_negatives.all()
    # a tie goes (scores saturate at 1.0): the region is as much like the look-alike as like the class
    tie = suppress_by_negatives(boxes[[0, 5]], np.array([1.0, 1.0], np.float32), np.array([0, 2]), 2, guards)
    assert tie.tolist() == [False, False]
    # near 1 a negative of the very region scores a hair lower (0.9977 against 0.998): within the margin in logits,
    # it goes; with no margin it would stay
    near = np.array([0.998, 0.9977], np.float32)
    assert suppress_by_negatives(boxes[[0, 5]], near, np.array([0, 2]), 2, guards, margin=0.5).tolist() == [False] * 2
    assert suppress_by_negatives(boxes[[0, 5]], near, np.array([0, 2]), 2, guards, margin=0.0).tolist() == [True, False]
    # a negative well below the class (0.5 against 0.9: 2.2 in logits) leaves it at any margin below that
    far = np.array([0.9, 0.5], np.float32)
    assert suppress_by_negatives(boxes[[0, 5]], far, np.array([0, 2]), 2, guards, margin=2.0).tolist() == [True, False]
    # a negative's offset (its shortfall where it was marked) is made up: 2.3 logits short, it still drops the class
    assert suppress_by_negatives(boxes[[0, 5]], far, np.array([0, 2]), 2, guards, margin=0.0, max_offset=3.0,
                                 offsets=np.array([2.3, 0.0, 0.0])).tolist() == [False, False]
    # up to the cap: offsets make up saturation, not a poor match
    assert suppress_by_negatives(boxes[[0, 5]], far, np.array([0, 2]), 2, guards, margin=0.0, max_offset=0.25,
                                 offsets=np.array([2.3, 0.0, 0.0])).tolist() == [True, False]
    assert suppress_by_negatives(boxes[[0, 5]], far, np.array([0, 2]), 2, guards, margin=0.0,
                                 offsets=np.array([0.0, 2.3, 2.3])).tolist() == [True, False]  # another's offset
    # offsets read from elsewhere are held to the most registration ever sets
    assert suppress_by_negatives(boxes[[0, 5]], far, np.array([0, 2]), 2, guards, margin=0.0,
                                 offsets=np.array([2.3, 0.0, 0.0])).tolist() == [True, False]


def test_a_negative_makes_up_its_shortfall_in_full_only_where_it_saturates_on_its_own_region():
    # both near 1: 0.9927 against 0.9966 is 0.77 logits, made up in full
    assert negative_offset(0.9966, 0.9927) == pytest.approx(0.768, abs=1e-3)
    # a poor match of its own region (0.5 against 0.9: 2.2 logits): only the small cap
    assert negative_offset(0.9, 0.5) == NEGATIVE_MAX_OFFSET
    # saturated, but far short of the class: the larger cap, not the whole gap
    assert negative_offset(0.999999, 0.995) == NEGATIVE_MAX_SATURATED_OFFSET
    assert negative_offset(0.9, 0.95) == 0.0  # it beats the class there already
    assert negative_offset(0.9, 0.88) == pytest.approx(np.log(9) - np.log(0.88 / 0.12))  # under the cap: in full


@pytest.fixture(scope="module")
def demo():
    det = Detector.from_pretrained()
    shots = coco_shots(DEMO_SET / "supports" / "instances.json", DEMO_SET / "supports", 3)
    for name, images, boxes in shots:
        det.add_class(name, images, boxes)
    return det, shots


def fresh(det):
    out = Detector(det.model, det.config)
    out.replace_classes(det.class_entries())
    out._bank.set_negatives(None, None)
    for e in out.class_entries():
        out.clear_negatives(e.name)
    return out


def test_a_detection_marked_wrong_is_gone_and_the_rest_stay(demo, tmp_path):
    det = fresh(demo[0])
    q = QUERIES[8]
    before = det.detect(q, 0.3)
    assert len(before) >= 4
    wrong = 0  # mark the top detection wrong, as an operator would in the console
    det.add_negatives(before.names[wrong], [q], [before.boxes_xyxy[wrong].tolist()])
    after = det.detect(q, 0.3)
    ious = [max((float(_iou(b, a)) for a, n in zip(after.boxes_xyxy, after.names) if n == before.names[wrong]),
                default=0.0) for b in before.boxes_xyxy[:1]]
    assert ious[0] < 0.5  # the marked box is gone
    kept = sum(any(n == m and _iou(b, a) > 0.8 for a, m in zip(after.boxes_xyxy, after.names))
               for b, n in zip(before.boxes_xyxy[1:], before.names[1:]))
    assert kept >= len(before) - 3  # the other detections stay (the marked class may lose a look-alike too)
    assert det.negative_counts()[before.names[wrong]] == 1
    # a one-shot negative may score its own region a hair below the 3-shot class (both saturated near 1): its
    # offset, that shortfall in logits as detection runs them (0 where it scores the region at least as high),
    # makes it up, so the marked box goes however the two round
    mark = next(e for e in det.class_entries() if e.name == before.names[wrong]).negatives
    assert mark.gaps().shape == (1,) and 0 <= mark.gaps()[0] <= NEGATIVE_MAX_SATURATED_OFFSET
    # the bank keeps it: format 2, loaded back into another detector, the same detections
    det.save_classes(tmp_path / "b.classes")
    assert read_header(tmp_path / "b.classes")["negatives"] == [
        int(n == before.names[wrong]) for n in det.classes]
    again = Detector(det.model, det.config)
    again.load_classes(tmp_path / "b.classes")
    same = again.detect(q, 0.3)
    assert same.names == after.names and np.allclose(same.scores, after.scores, atol=1e-4)
    loaded = next(e for e in again.class_entries() if e.name == before.names[wrong]).negatives
    assert np.allclose(loaded.gaps(), mark.gaps(), atol=1e-6)


def _iou(a, b) -> float:
    lt, rb = np.maximum(a[:2], b[:2]), np.minimum(a[2:], b[2:])
    inter = np.clip(rb - lt, 0, None).prod()
    return inter / ((a[2:] - a[:2]).prod() + (b[2:] - b[:2]).prod() - inter)


def test_a_negative_that_is_the_class_own_shot_is_refused_and_changes_nothing(demo, tmp_path):
    det = fresh(demo[0])
    name, images, boxes = demo[1][0]
    before = det.detect(QUERIES[3], 0.3)
    with pytest.raises(ValueError, match=f"class '{name}''s own shot 1"):
        det.add_negatives(name, [images[1]], [boxes[1]])
    with pytest.raises(ValueError, match="own shot"):
        det.add_negatives(None, [images[1]], [boxes[1]])  # shared: checked against every class
    assert det.negative_counts() == {**{n: 0 for n in det.classes}, None: 0}
    after = det.detect(QUERIES[3], 0.3)
    assert after.names == before.names and np.array_equal(after.scores, before.scores)
    with pytest.raises(KeyError, match="no class named 'ring'"):
        det.add_negatives("ring", [images[0]], [boxes[0]])
    # a bad region is named as a negative's region, not as a class called "negatives of ..."
    with pytest.raises(ValueError, match=f"^negatives of '{name}' region 0: box .* lies outside"):
        det.add_negatives(name, [images[0]], [[-50, 0, 10, 10]])
    with pytest.raises(ValueError, match="^shared negatives: 1 images but 2 boxes"):
        det.add_negatives(None, [images[0]], [[0, 0, 10, 10], [0, 0, 5, 5]])


def test_shared_negatives_guard_every_class_and_a_full_set_keeps_the_newest(demo, tmp_path):
    det = fresh(demo[0])
    q = QUERIES[5]
    d = det.detect(q, 0.3)
    assert len(d) >= 2
    regions = [d.boxes_xyxy[i].tolist() for i in range(min(len(d), 3))]
    assert det.add_negatives(None, [q] * len(regions), regions, max_negatives=2) == 2
    shared = det.bank_state().shared
    newest, _ = support_shots("x", [q] * 2, regions[-2:], det.support_size, det.support_context)
    assert np.array_equal(shared.crops.crops, newest)  # the newest two of those marked
    det.save_classes(tmp_path / "s.classes")
    meta = read_header(tmp_path / "s.classes")
    assert meta["shared_negatives"] == 2 and meta["format"] == "airdet-classes/2"
    other = Detector(det.model, det.config)
    other.load_classes(tmp_path / "s.classes")
    assert other.negative_counts()[None] == 2
    # a damaged negative count in the header is refused, named
    raw = (tmp_path / "s.classes").read_bytes()
    n = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8: 8 + n])
    header["__metadata__"]["shared_negatives"] = "3"
    blob = json.dumps(header).encode()
    (tmp_path / "bad.classes").write_bytes(len(blob).to_bytes(8, "little") + blob + raw[8 + n:])
    with pytest.raises(ClassBankError, match="negative"):
        other.load_classes(tmp_path / "bad.classes")
    assert other.negative_counts()[None] == 2  # unchanged


def test_a_failed_offset_measurement_leaves_the_negatives_as_they_were(demo, monkeypatch):
    det = fresh(demo[0])
    d = det.detect(QUERIES[8], 0.3)
    det.add_negatives(d.names[0], [QUERIES[8]], [d.boxes_xyxy[0].tolist()])
    before = next(e for e in det.class_entries() if e.name == d.names[0]).negatives

    def broken(*args, **kwargs):
        raise RuntimeError("engine failed")
    monkeypatch.setattr("airdet.classes.registry.shortfalls", broken)
    with pytest.raises(RuntimeError, match="engine failed"):
        det.add_negatives(d.names[0], [QUERIES[8]], [d.boxes_xyxy[1].tolist()])
    after = next(e for e in det.class_entries() if e.name == d.names[0]).negatives
    assert len(after) == 1 and np.array_equal(after.crops.crops, before.crops.crops)
    assert np.array_equal(after.gaps(), before.gaps())


def test_a_bank_from_before_the_saturation_rule_detects_as_it_did(demo, tmp_path):
    det = fresh(demo[0])
    d = det.detect(QUERIES[8], 0.3)
    name = d.names[0]
    det.add_negatives(name, [QUERIES[8]], [d.boxes_xyxy[0].tolist()])
    neg = next(e for e in det.class_entries() if e.name == name).negatives
    det._bank.set_negatives(name, Negatives(neg.prototypes, neg.crops, np.array([0.6])))  # a raw shortfall
    det.save_classes(tmp_path / "new.classes")
    raw = (tmp_path / "new.classes").read_bytes()
    n = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8: 8 + n])
    assert header["__metadata__"].pop("negative_offsets") == "saturation"
    header["__metadata__"].pop("header_sha256")  # a bank written then had neither field
    blob = json.dumps(header).encode()
    (tmp_path / "old.classes").write_bytes(len(blob).to_bytes(8, "little") + blob + raw[8 + n:])
    for path, want in [("new.classes", 0.6), ("old.classes", NEGATIVE_MAX_OFFSET)]:
        other = Detector(det.model, det.config)
        other.load_classes(tmp_path / path)
        loaded = next(e for e in other.class_entries() if e.name == name).negatives
        assert loaded.gaps().tolist() == pytest.approx([want])  # the old one capped as detection then capped it
