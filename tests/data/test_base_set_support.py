import numpy as np
import pytest

from airdet.data.base_set import prepare_base_set
from airdet.data.dataset import DatasetError, load_coco
from airdet.data.support import SupportPool
from airdet.images import crop_support
from tests.fixtures import make_coco


def test_base_set_records_one_class_each_and_reports_removals(tmp_path):
    ds = load_coco(make_coco(tmp_path, 10), tmp_path / "images")
    records, report = prepare_base_set(ds, base_ids=[1, 2], min_area=70 * 70)
    assert all(r.category_id in (1, 2) for r in records)
    keys = [(r.image_id, r.category_id) for r in records]
    assert len(keys) == len(set(keys))
    kept = sum(len(r.boxes_xyxy) for r in records)
    removed_boxes = sum(b for _, _, b in report.steps)
    assert kept + removed_boxes == len(ds.annotations)
    big = [a for a in ds.annotations if a.category_id in (1, 2) and a.bbox_xywh[2] * a.bbox_xywh[3] >= 70 * 70]
    assert kept == len(big)
    assert "drop boxes under 4900 px area" in str(report)
    strict, _ = prepare_base_set(ds, base_ids=[1, 2], min_area=70 * 70, drop_images_with_tiny=True)
    # Whole images with any tiny base box go: exactly the records of images whose base boxes are all big.
    tiny_images = {a.image_id for a in ds.annotations
                   if a.category_id in (1, 2) and a.bbox_xywh[2] * a.bbox_xywh[3] < 70 * 70}
    assert tiny_images, "the fixture should hold some tiny base boxes"
    assert [(r.image_id, r.category_id) for r in strict] == [k for k in keys if k[0] not in tiny_images]


def test_support_crop_geometry():
    img = np.zeros((100, 200, 3), np.uint8)
    img[40:60, 90:130] = 255  # a 40 x 20 object
    crop, box = crop_support(img, [90, 40, 130, 60], size=72, context=16)
    assert crop.shape == (72, 72, 3)
    # Side = 40 + 2 * 16 = 72, so the scale is 1: the box sits centred with 16 px margins on its long side.
    np.testing.assert_allclose(box, [16, 26, 56, 46])
    assert crop[36, 36].min() == 255 and crop[5, 5].max() == 0
    # Near the border the square is zero-padded, not shifted.
    crop, box = crop_support(img, [0, 0, 20, 20], size=52, context=16)
    np.testing.assert_allclose(box, [16, 16, 36, 36])
    assert crop[:16].max() == 0


def test_support_pool_never_uses_excluded_images(tmp_path):
    ds = load_coco(make_coco(tmp_path, 12), tmp_path / "images")
    test_images = set(sorted(ds.images)[:6])
    pool = SupportPool(ds, [1, 2, 3], exclude_images=test_images)
    rng = np.random.default_rng(0)
    for c in (1, 2, 3):
        n = len({s.image_id for s in pool.candidates[c]})
        shots = pool.sample(c, min(n, 2), rng)
        assert not {s.image_id for s in shots} & test_images
        assert len({s.image_id for s in shots}) == len(shots)  # K different images
        with pytest.raises(DatasetError, match="fewer than K"):
            pool.sample(c, n + 1, rng)
