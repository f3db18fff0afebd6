"""pycocotools' COCOeval on one support group's detections: the 12 summary metrics, per-class AP, PR curves."""
from __future__ import annotations

import contextlib
import io

import numpy as np

# COCOeval's 12 summary metrics, then AP over the near objects: those covering at least NEAR_SHARE of their frame
# (a robot that drives up to an object sees it fill the frame; COCO's "large" starts at 96 x 96 px, 3 % of 640x480)
METRICS = ("AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100", "ARs", "ARm", "ARl", "APnear")
NEAR_SHARE = 0.25


def coco_metrics(gt: dict, results: list[dict], category_ids: list[int], image_ids: list[int]
                 ) -> tuple[dict[str, float], dict[int, float], object]:
    """COCOeval (bbox) restricted to the given classes and images.

    Returns:
        (the 12 summary metrics and APnear in percent, per-class AP in percent, the COCOeval object for PR curves).
        With no detections at all, every metric is 0; a metric whose objects the images do not hold (no near
        object, say) is 0 too, as COCOeval's -1 is clipped.
    """
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = gt
        coco_gt.createIndex()
        if not results:
            return {m: 0.0 for m in METRICS}, {c: 0.0 for c in category_ids}, None
        coco_dt = coco_gt.loadRes(results)
        ev = COCOeval(coco_gt, coco_dt, "bbox")
        ev.params.catIds = list(category_ids)
        ev.params.imgIds = list(image_ids)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
        stats = {m: float(max(v, 0.0)) * 100 for m, v in zip(METRICS, ev.stats)}
        stats["APnear"] = near_ap(coco_gt, coco_dt, category_ids, image_ids)
    return stats, per_class_ap(ev), ev


def near_ap(coco_gt, coco_dt, category_ids: list[int], image_ids: list[int]) -> float:
    """AP (IoU 0.5:0.95, 100 detections) over the objects whose area is at least ``NEAR_SHARE`` of their image's,
    in percent (0 without such objects). COCOeval's area ranges are absolute: the frames' median area sets it."""
    from pycocotools.cocoeval import COCOeval

    wanted = set(image_ids)
    areas = [img["width"] * img["height"] for img in coco_gt.dataset["images"] if img["id"] in wanted]
    if not areas:
        return 0.0
    ev = COCOeval(coco_gt, coco_dt, "bbox")
    ev.params.catIds, ev.params.imgIds = list(category_ids), list(image_ids)
    ev.params.areaRng, ev.params.areaRngLbl = [[NEAR_SHARE * float(np.median(areas)), 1e10]], ["near"]
    ev.evaluate()
    ev.accumulate()
    p = ev.eval["precision"][:, :, :, 0, -1]
    return float(p[p > -1].mean() * 100) if (p > -1).any() else 0.0


def per_class_ap(ev, iou_index: int | None = None) -> dict[int, float]:
    """AP per class in percent from an evaluated COCOeval: over IoU 0.5:0.95, or at one IoU threshold
    (``iou_index`` 0 = IoU 0.5); all areas, 100 detections; 0 for a class without any valid precision."""
    precision = ev.eval["precision"]  # [T, R, K, A, M]: IoU, recall, class, area, maxDets
    ious = slice(None) if iou_index is None else slice(iou_index, iou_index + 1)
    out = {}
    for k, c in enumerate(ev.params.catIds):
        p = precision[ious, :, k, 0, -1]
        out[int(c)] = float(p[p > -1].mean() * 100) if (p > -1).any() else 0.0
    return out


def pr_curve(ev, category_id: int) -> list[float]:
    """Precision at the 101 recall points, IoU 0.5, all areas, 100 detections (zeros without an evaluation)."""
    if ev is None:
        return [0.0] * 101
    k = [int(c) for c in ev.params.catIds].index(category_id)
    return np.clip(ev.eval["precision"][0, :, k, 0, -1], 0, None).tolist()
