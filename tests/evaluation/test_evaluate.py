import contextlib
import io
import json

import numpy as np
import pytest
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from airdet.data.dataset import DatasetError, load_coco
from airdet.evaluation.coco_metrics import METRICS, coco_metrics
from airdet.evaluation.evaluate import EvalConfig, evaluate
from airdet.evaluation.report import write_report
from airdet.structures import Detections
from tests.fixtures import make_coco


class GroundTruthOracle:
    """Test double of a few-shot method: returns the test set's true boxes (with jitter) for registered classes.

    It only stands in for a *detector* so that the evaluator's arithmetic can be checked against known answers.
    """

    def __init__(self, dataset, jitter=0.0, seed=0):
        self.dataset, self.jitter, self.rng = dataset, jitter, np.random.default_rng(seed)
        self.classes, self.seen_supports = [], []
        self._by_pixels = {}

    def add_class(self, name, images, boxes, replace=False):
        self.classes.append(name)
        self.seen_supports.append([b for b in boxes])

    def remove_class(self, name):
        self.classes.remove(name)

    def detect(self, image, score_threshold=0.3):
        key = image.tobytes()[:2048]
        if not self._by_pixels:
            from airdet.images import load_image

            self._by_pixels = {load_image(self.dataset.image_path(i)).tobytes()[:2048]: i for i in self.dataset.images}
        image_id = self._by_pixels[key]
        boxes, scores, labels = [], [], []
        for a in self.dataset.annotations_of_image(image_id):
            name = self.dataset.categories[a.category_id]
            if name in self.classes:
                boxes.append(np.array(a.bbox_xyxy) + self.rng.normal(0, self.jitter, 4))
                scores.append(0.9)
                labels.append(self.classes.index(name))
        return Detections(np.array(boxes, np.float32).reshape(-1, 4), np.array(scores, np.float32),
                          np.array(labels, np.int64), list(self.classes))


def test_coco_metrics_equal_pycocotools(tmp_path):
    ds = load_coco(make_coco(tmp_path, 8), tmp_path / "images")
    rng = np.random.default_rng(0)
    results = [{"image_id": a.image_id, "category_id": a.category_id, "score": float(rng.random()),
                "bbox": list(np.array(a.bbox_xywh) + rng.normal(0, 4, 4))} for a in ds.annotations]
    results += [{"image_id": 1, "category_id": 2, "score": 0.99, "bbox": [1.0, 1.0, 30.0, 30.0]}]
    ours, per_class, _ = coco_metrics(ds.to_coco_dict(), results, [1, 2], sorted(ds.images))
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO()
        gt.dataset = ds.to_coco_dict()
        gt.createIndex()
        ev = COCOeval(gt, gt.loadRes(results), "bbox")
        ev.params.catIds = [1, 2]
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    for m, v in zip(METRICS, ev.stats):
        assert ours[m] == pytest.approx(max(v, 0) * 100)
    assert np.mean(list(per_class.values())) == pytest.approx(ours["AP"], abs=1e-6)
    empty, _, _ = coco_metrics(ds.to_coco_dict(), [], [1, 2], sorted(ds.images))
    assert all(v == 0 for v in empty.values())


def test_protocol_groups_mean_std_and_disjoint_supports(tmp_path):
    ds = load_coco(make_coco(tmp_path, 16, seed=1), tmp_path / "images")
    test = ds.subset(set(sorted(ds.images)[:8]), name="fixture")
    oracle = GroundTruthOracle(test)
    report = evaluate(oracle, test, [1, 2, 3], support_source=ds, cfg=EvalConfig(shots=[1, 2], seeds=[0, 1, 2]),
                      progress=False)
    assert set(report["shots"]) == {1, 2}
    for k, res in report["shots"].items():
        assert len(res["groups"]) == 3
        assert res["mean"]["AP"] == pytest.approx(100.0) and res["std"]["AP"] == pytest.approx(0.0)
        for g in res["groups"]:
            used = {s["image_id"] for shots in g["supports"].values() for s in shots}
            assert not used & set(test.images), "a support came from a test image"
            assert all(len(v) == k for v in g["supports"].values())
    groups = [g["supports"] for g in report["shots"][2]["groups"]]
    assert groups[0] != groups[1]  # different seeds, different supports
    paths = write_report(report, tmp_path / "out")
    assert json.loads((tmp_path / "out" / "report.json").read_text())["shots"]["1"]["mean"]["AP"] == pytest.approx(100)
    assert "± 0.00" in (tmp_path / "out" / "report.md").read_text()
    assert all(p.is_file() for p in paths)


def test_std_over_groups_and_fixed_support_file(tmp_path):
    ds = load_coco(make_coco(tmp_path, 16, seed=2), tmp_path / "images")
    test = ds.subset(set(sorted(ds.images)[:8]))
    noisy = GroundTruthOracle(test, jitter=6.0)
    report = evaluate(noisy, test, [1, 2], support_source=ds, cfg=EvalConfig(shots=[1], seeds=[0, 1, 2]), progress=False)
    aps = [g["stats"]["AP"] for g in report["shots"][1]["groups"]]
    assert report["shots"][1]["mean"]["AP"] == pytest.approx(np.mean(aps))
    assert report["shots"][1]["std"]["AP"] == pytest.approx(np.std(aps))
    pool_img = sorted(set(ds.images) - set(test.images))[0]
    a = [x for x in ds.annotations_of_image(pool_img)][0]
    sfile = tmp_path / "supports.json"
    sfile.write_text(json.dumps({"shots": 1, "groups": [{str(a.category_id): [
        {"image_id": pool_img, "bbox_xyxy": a.bbox_xyxy}]}]}))
    report = evaluate(GroundTruthOracle(test), test, [a.category_id], support_source=ds, support_file=sfile,
                      progress=False)
    assert report["shots"][1]["groups"][0]["supports"][a.category_id][0]["image_id"] == pool_img
    bad = tmp_path / "bad.json"
    test_img = sorted(test.images)[0]
    bad.write_text(json.dumps({"shots": 1, "groups": [{str(a.category_id): [
        {"image_id": test_img, "bbox_xyxy": [0, 0, 5, 5]}]}]}))
    with pytest.raises(DatasetError, match="are test images"):
        evaluate(GroundTruthOracle(test), test, [a.category_id], support_source=ds, support_file=bad, progress=False)


def test_too_few_support_candidates_is_a_clear_error(tmp_path):
    ds = load_coco(make_coco(tmp_path, 6), tmp_path / "images")
    test = ds.subset(set(sorted(ds.images)[:4]))
    with pytest.raises(DatasetError, match="fewer than K=5"):
        evaluate(GroundTruthOracle(test), test, [1], support_source=ds, cfg=EvalConfig(shots=[5], seeds=[0]),
                 progress=False)


def test_ap_over_near_objects_counts_only_objects_covering_a_quarter_of_their_frame():
    gt = {"images": [{"id": 1, "width": 100, "height": 100}, {"id": 2, "width": 100, "height": 100}],
          "categories": [{"id": 1, "name": "box"}],
          "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [0, 0, 80, 70], "area": 5600,
                           "iscrowd": 0},
                          {"id": 2, "image_id": 2, "category_id": 1, "bbox": [80, 80, 10, 10], "area": 100,
                           "iscrowd": 0}]}
    found = [{"image_id": 1, "category_id": 1, "bbox": [0, 0, 80, 70], "score": 0.9}]  # the near one only
    stats, _, _ = coco_metrics(gt, found, [1], [1, 2])
    assert stats["APnear"] == pytest.approx(100.0) and stats["AP"] < 60
    missed = [{"image_id": 2, "category_id": 1, "bbox": [80, 80, 10, 10], "score": 0.9}]  # the small one only
    stats, _, _ = coco_metrics(gt, missed, [1], [1, 2])
    assert stats["APnear"] == 0.0 and stats["APs"] == pytest.approx(100.0)
