"""Negatives (``add_negatives``): the rule on its own, a marked false positive gone from the shipped model's
detections and the rest kept (a small one too, in the classes' own engine call), a class's own shot refused, the
newest kept, and banks of every offsets rule."""
import json

import numpy as np
import pytest

from airdet import Detector
from airdet.classes.coco import coco_shots
from airdet.classes import ClassBankError, Negatives, read_header
from airdet.defaults import NEGATIVE_MAX_OFFSET, NEGATIVE_UNTAGGED_OFFSET
from airdet.pretrained import DEMO_SET
from airdet.classes.entries import DetectionSet
from airdet.classes.negatives import negative_inputs, negative_offset, negatives_win
from airdet.structures import ClassPrototypes
from airdet.classes.shots import support_shots

QUERIES = sorted((DEMO_SET / "queries").glob("*.jpg"))


def test_the_rule_drops_a_detection_its_negative_scores_at_least_as_high_on_its_own_box():
    protos = ClassPrototypes({"res4": np.zeros((2, 4), np.float32)}, np.zeros((2, 3, 2, 2), np.float32))
    negs = ClassPrototypes({"res4": np.zeros((3, 4), np.float32)}, np.arange(36, dtype=np.float32).reshape(3, 3, 2, 2))
    dset = DetectionSet(["a", "b"], protos, negs, np.array([0, 1, -1]), np.zeros(2), np.array([0.5, 9.0, 0.0]))
    inputs = negative_inputs(dset, margin=0.05)
    assert np.array_equal(inputs.roi, negs.roi) and inputs.guards.tolist() == [0, 1, -1]
    # slack: the margin plus each offset, an offset read from elsewhere held to the most registration ever sets
    assert inputs.slack.tolist() == pytest.approx([0.55, 0.05 + NEGATIVE_MAX_OFFSET, 0.05])
    assert negative_inputs(DetectionSet(["a"], protos, None, np.zeros(0, np.int64), np.zeros(1))) is None
    # a tie goes: near 1 both saturate, and a look-alike that ties the class there is one
    assert negatives_win(np.array([2.0, 1.0, -np.inf]), np.array([2.0, 1.5, -3.0])).tolist() == [True, False, False]


def test_a_negative_makes_up_its_shortfall_on_its_own_box_in_full_up_to_the_cap():
    # both near 1: 0.9927 against 0.9966 is 0.77 logits, made up in full
    assert negative_offset(0.9966, 0.9927) == pytest.approx(0.768, abs=1e-3)
    # a one-shot negative well below the 3-shot class on its own box (0.42 against 0.65): in full as well
    assert negative_offset(0.65, 0.42) == pytest.approx(np.log(0.65 / 0.35) - np.log(0.42 / 0.58))
    assert negative_offset(0.9, 0.95) == 0.0  # it beats the class there already
    # a last guard: never more than NEGATIVE_MAX_OFFSET logits
    assert negative_offset(0.9999, 0.001) == NEGATIVE_MAX_OFFSET == 4.0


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
    # a one-shot negative may score its own region below the 3-shot class: its offset, that shortfall in logits on
    # the class's own box (0 where it scores the region at least as high), makes it up, so the marked box goes
    mark = next(e for e in det.class_entries() if e.name == before.names[wrong]).negatives
    assert mark.gaps().shape == (1,) and 0 <= mark.gaps()[0] <= NEGATIVE_MAX_OFFSET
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


@pytest.mark.slow
def test_a_small_marked_box_goes_and_the_negatives_ride_in_the_classes_engine_call(demo, monkeypatch):
    det = fresh(demo[0])
    # the smallest detection of the demo scenes (a negative run as a class of its own had no proposal there)
    found = [(float(np.sqrt(np.prod(b[2:] - b[:2]))), q, b, n) for q in QUERIES[:12]
             for d in [det.detect(q, 0.3)] for b, n in zip(d.boxes_xyxy, d.names)]
    side, q, box, name = min(found, key=lambda f: f[0])
    assert side < 32
    det.add_negatives(name, [q], [box.tolist()])
    calls = []
    run_at = det._run_at
    monkeypatch.setattr(det, "_run_at", lambda *a, **k: calls.append(a[4] if len(a) > 4 else k.get("negatives"))
                        or run_at(*a, **k))
    after = det.detect(q, 0.3)
    assert not any(n == name and _iou(b, box) >= 0.5 for b, n in zip(after.boxes_xyxy, after.names))
    # one engine call per scale (the shipped default runs the near pass too), the negatives scored in each
    assert len(calls) == 1 + len(det.query_scales.extra) and all(c is not None for c in calls)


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
    assert header["__metadata__"].pop("negative_offsets") == "same-box"
    header["__metadata__"].pop("header_sha256")  # a bank written then had neither field
    blob = json.dumps(header).encode()
    (tmp_path / "old.classes").write_bytes(len(blob).to_bytes(8, "little") + blob + raw[8 + n:])
    for path, want in [("new.classes", 0.6), ("old.classes", NEGATIVE_UNTAGGED_OFFSET)]:
        other = Detector(det.model, det.config)
        other.load_classes(tmp_path / path)
        loaded = next(e for e in other.class_entries() if e.name == name).negatives
        assert loaded.gaps().tolist() == pytest.approx([want])  # the old one capped as detection then capped it
