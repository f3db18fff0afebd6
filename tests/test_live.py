"""The live detector (``airdet.live``): every class verb persisted before it returns, all or nothing, whatever part
of the change fails; and the one JSON shape, the profiles and ``airdet.load`` it is opened through."""
from __future__ import annotations

import json

import numpy as np
import pytest

import airdet
from airdet.api import Detector
from airdet.classes import read_header
from airdet.classes.bank_file import remove_from_file
from airdet.config import ConfigError
from airdet.live import BankSaveError, LiveDetector
from tests.fixtures import scene_frames, tiny_detector


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return tiny_detector(tmp_path_factory.mktemp("live"))[1]


def two_classes(ckpt, bank):
    live = LiveDetector(Detector.from_checkpoint(ckpt), bank)
    frames = scene_frames(3, seed=2)
    live.add_class("star", frames[:2], [[10, 10, 60, 60], [20, 20, 90, 90]])
    live.add_class("ring", frames[1:], [[30, 30, 100, 100], [5, 5, 70, 70]])
    return live, frames


def test_a_change_that_fails_half_way_puts_everything_back(ckpt, tmp_path, monkeypatch):
    bank = tmp_path / "b.classes"
    live, frames = two_classes(ckpt, bank)
    live.calibrate(rate=0.5)  # calibrated scores on: an added class is calibrated as part of the add
    before, entries = bank.read_bytes(), live.detector.class_entries()

    def broken(*args, **kwargs):
        raise RuntimeError("the engine failed while re-calibrating")

    monkeypatch.setattr("airdet.classes.registry.calib.background_shifts", broken)
    for verb, args in [("add_class", ("cross", frames[:1], [[0, 0, 50, 50]])),
                       ("add_shots", ("star", frames[2:], [[40, 40, 90, 90]])),
                       ("add_negatives", ("star", frames[2:], [[60, 10, 120, 70]]))]:
        with pytest.raises(RuntimeError, match="re-calibrating"):
            getattr(live, verb)(*args)
        # the class was added, or its shots or negatives, then the calibration failed: all of it is undone
        assert live.classes == ["star", "ring"] and bank.read_bytes() == before
        assert [(e.name, e.shots, e.calibration) for e in live.detector.class_entries()] == \
            [(e.name, e.shots, e.calibration) for e in entries]
        assert live.detector.negative_counts() == {"star": 0, "ring": 0, None: 0}
    assert live.calibrated_scores


def test_a_failed_save_leaves_memory_as_the_file(ckpt, tmp_path, monkeypatch):
    bank = tmp_path / "b.classes"
    live, frames = two_classes(ckpt, bank)
    before = bank.read_bytes()

    def full(*_):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(live.detector, "save_classes", full)
    with pytest.raises(BankSaveError, match="nothing was changed"):
        live.remove_class("ring")
    with pytest.raises(BankSaveError):
        live.calibrate(rate=0.5)
    assert live.classes == ["star", "ring"] and not live.calibrated_scores and bank.read_bytes() == before
    assert live.detector.calibration_background is None


def test_removing_a_class_keeps_every_other_class_s_calibration(ckpt, tmp_path):
    bank = tmp_path / "b.classes"
    live, _ = two_classes(ckpt, bank)
    shifts = live.calibrate(rate=0.5).shifts
    remove_from_file(bank, "star")  # `airdet classes remove`: the file alone
    assert read_header(bank)["calibration"] == [shifts["ring"]]
    again = LiveDetector(Detector.from_checkpoint(ckpt), bank)
    assert again.remove_class("ring") == [] and not bank.exists()  # the last class: no file


def test_detections_have_one_json_shape(ckpt, tmp_path):
    live, frames = two_classes(ckpt, None)
    dets = live.detect(frames[0], 0.0)
    out = dets.to_json(track_ids=list(range(len(dets))))
    assert len(out) == len(dets) > 0 and json.loads(json.dumps(out)) == out
    assert set(out[0]) == {"box", "score", "name", "track_id"} and out[0]["name"] in live.classes
    np.testing.assert_allclose([d["box"] for d in out], dets.boxes_xyxy, atol=0.006)
    live.set_calibrated_scores(True)
    assert "raw_score" in live.detect(frames[0], 0.0).to_json()[0]


def test_a_profile_is_config_overrides_and_composes_with_set(ckpt):
    det = airdet.load(ckpt, profile="accurate")
    assert det.query_scales.extra == (720,)
    det = airdet.load(ckpt, profile="accurate", overrides=["model.input.extra_test_sizes=[600]"])
    assert det.query_scales.extra == (600,)  # the given override after the profile's: it wins
    det.set_profile("near")  # a frame-filling object brought to the size the model trained on, and only such
    assert (det.query_scales.extra, det.query_scales.min_box) == ((288,), 192.0)
    det.set_profile("fast")
    assert (det.query_scales.extra, det.query_scales.min_box) == ((), 0.0)
    det.apply_overrides(["model.input.extra_test_sizes=[640]", "model.input.extra_test_max_box=48"])
    assert det.query_scales.extra == (640,) and det.query_scales.max_box == 48.0
    with pytest.raises(ConfigError, match="cannot change on an opened detector"):
        det.apply_overrides(["model.rpn.nms_thresh=0.5"])
    with pytest.raises(ConfigError, match="did you mean 'model.input.extra_test_sizes'"):
        det.apply_overrides(["model.input.extra_test_size=[640]"])
    with pytest.raises(ValueError, match="unknown profile"):
        airdet.load(ckpt, profile="fastest")


def test_load_names_what_it_cannot_open(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint or exported folder"):
        airdet.load(tmp_path / "missing.safetensors")
    with pytest.raises(KeyError, match="no shipped model 'nope'"):
        airdet.load("nope")


@pytest.mark.slow
def test_calibration_counts_the_negatives_and_warns_when_it_loses_a_class_s_own_shots(two):
    from airdet.images import load_image
    from airdet.pretrained import DEMO_SET

    queries = sorted((DEMO_SET / "queries").glob("*.jpg"))
    background = [load_image(q) for q in queries[12:18]]
    plain = LiveDetector(Detector(two.model, two.config))
    plain.detector.replace_classes(two.class_entries())
    marked = LiveDetector(Detector(two.model, two.config))
    marked.detector.replace_classes(two.class_entries())
    name = marked.classes[0]
    alarms = [(float(s), i, box.tolist()) for i, f in enumerate(background)
              for box, s, n in zip(*(lambda d: (d.boxes_xyxy, d.scores, d.names))(marked.detect(f, 0.05)))
              if n == name]
    _, i, box = max(alarms)  # the class's top false alarm over the frames: what sets its shift at 1 per 6 frames
    marked.add_negatives(name, [background[i]], [box])
    without, with_negative = plain.calibrate(0.1, background), marked.calibrate(0.1, background)
    assert with_negative.shifts[name] < without.shifts[name]  # a false alarm a negative removes counts for none
    # calibrated on the class's own frames, their objects not left out: every shot it detected there is lost
    frames = [load_image(DEMO_SET / "supports" / f"{i:05d}.jpg") for i in range(10)]
    strict = plain.calibrate(0.01, frames)
    assert strict.warnings and all(lost == raw for lost, raw in strict.shots_below.values())
    assert "calibrate at a higher rate" in strict.warnings[0] and strict.to_json()["warnings"] == strict.warnings


def test_kept_frames_and_the_class_count_are_bounded(ckpt, monkeypatch):
    import airdet.live as live_module
    from airdet.live import ShotFrames

    kept = ShotFrames()
    kept.record([np.zeros((400, 20_000, 3), np.uint8)], [[10, 10, 200, 200]])  # a panorama
    (frame,), ((box,),) = kept.frames()
    assert frame.shape[0] * frame.shape[1] <= 1.01 * live_module.SHOT_FRAME_PIXELS  # to a pixel of rounding
    assert box[2] == pytest.approx(200 * frame.shape[1] / 20_000, rel=0.01)  # the box follows the shrink
    monkeypatch.setattr(live_module, "MAX_LIVE_CLASSES", 2)
    live, frames = two_classes(ckpt, None)
    with pytest.raises(ValueError, match="limit of 2"):
        live.add_class("cross", frames[:1], [[0, 0, 50, 50]])
    live.add_class("star", frames[:1], [[0, 0, 50, 50]], replace=True)  # a replacement takes no room
    assert live.classes == ["star", "ring"]
