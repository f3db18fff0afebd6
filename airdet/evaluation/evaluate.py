"""The paper's protocol: N-way K-shot detection of the evaluated (novel) classes, supports sampled under G seeds
from a pool disjoint from the test images, pycocotools' COCOeval per group, then mean +/- std over groups.

Works with anything that has ``add_class(name, images, boxes)``, ``remove_class(name)``, ``classes`` and
``detect(image, score_threshold) -> Detections``: the AirDet ``Detector`` and the classical baselines alike.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from ..defaults import EVAL_SCORE_THRESHOLD, SCORE_THRESHOLD
from ..data.dataset import DatasetError, DetectionDataset
from ..data.support import SupportPool, SupportShot, load_support_file
from ..images import load_image
from ..structures import Detections
from .coco_metrics import METRICS, coco_metrics, pr_curve


class FewShotMethod(Protocol):
    classes: list[str]

    def add_class(self, name: str, images: list, boxes: list, replace: bool = False) -> None: ...

    def remove_class(self, name: str) -> None: ...

    def detect(self, image, score_threshold: float = SCORE_THRESHOLD) -> Detections: ...


@dataclass
class EvalConfig:
    """Args of ``evaluate``: the shots to test, the G support-group seeds, and post-processing."""

    shots: list[int] = field(default_factory=lambda: [1, 2, 3, 5])
    seeds: list[int] = field(default_factory=lambda: list(range(5)))
    score_threshold: float = EVAL_SCORE_THRESHOLD  # airdet.defaults says why not SCORE_THRESHOLD
    max_dets: int = 100
    min_support_area: float = 0.0


def _progress(iterable, total: int, desc: str, enabled: bool):
    if not enabled:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, leave=False, dynamic_ncols=True)


def sample_support_group(pool: SupportPool, category_ids: list[int], shots: int, seed: int
                         ) -> dict[int, list[SupportShot]]:
    """The protocol's support group ``seed`` at K = ``shots``: K shots per class from ``default_rng([seed, K])``.

    Every method evaluated with the same pool and seed sees the same supports.
    """
    rng = np.random.default_rng([seed, shots])
    return {c: pool.sample(c, shots, rng) for c in category_ids}


def run_group(method: FewShotMethod, test: DetectionDataset, support_source: DetectionDataset,
              supports: dict[int, list[SupportShot]], cfg: EvalConfig, progress: bool = False,
              on_image: Callable[[int, np.ndarray, Detections, float], None] | None = None
              ) -> tuple[list[dict], float, float]:
    """Register one support group, detect in every test image. Returns (COCO results, detect s, register s).

    ``on_image(image_id, image [H, W, 3] uint8, detections, detect seconds)`` is called after each image.
    """
    for name in list(method.classes):
        method.remove_class(name)
    t0 = time.perf_counter()
    names = {}
    for c, shots in supports.items():
        name = test.categories[c]
        names[name] = c
        images = [load_image(support_source.image_path(s.image_id)) for s in shots]
        method.add_class(name, images, [s.box_xyxy for s in shots])
    t_register = time.perf_counter() - t0
    results, t_detect = [], 0.0
    for image_id in _progress(sorted(test.images), len(test.images), "images", progress):
        image = load_image(test.image_path(image_id))
        t0 = time.perf_counter()
        dets = method.detect(image, score_threshold=cfg.score_threshold)
        seconds = time.perf_counter() - t0
        t_detect += seconds
        if on_image:
            on_image(image_id, image, dets, seconds)
        for box, score, name in list(zip(dets.boxes_xyxy, dets.scores, dets.names))[: cfg.max_dets]:
            x1, y1, x2, y2 = (float(v) for v in box)
            results.append({"image_id": image_id, "category_id": names[name], "bbox": [x1, y1, x2 - x1, y2 - y1],
                            "score": float(score)})
    return results, t_detect, t_register


def evaluate(method: FewShotMethod, test: DetectionDataset, category_ids: list[int],
             support_source: DetectionDataset | None = None, cfg: EvalConfig | None = None,
             support_file: str | Path | None = None, progress: bool = True,
             on_group: Callable[[int, int, dict], None] | None = None) -> dict:
    """Run the protocol and return the report (see ``write_report`` for the files).

    Args:
        method: the detector or baseline.
        test: test images and ground truth.
        category_ids: the evaluated classes (the novel ones).
        support_source: where supports come from (default: ``test`` itself); its images that are also test images
            (same file) are never used as supports.
        cfg: shots, seeds and thresholds.
        support_file: a fixed published support set instead of sampled groups.
        progress: show progress bars.
        on_group: callback(shots, group index, group result) after each group.
    """
    cfg = cfg or EvalConfig()
    source = support_source or test
    test_files = {test.image_path(i).resolve() for i in test.images}
    excluded = {i for i in source.images if source.image_path(i).resolve() in test_files}
    pool = SupportPool(source, category_ids, exclude_images=excluded, min_area=cfg.min_support_area)
    gt = test.to_coco_dict()
    image_ids = sorted(test.images)
    plan: list[tuple[int, int, dict[int, list[SupportShot]]]] = []
    if support_file is not None:
        k, groups = load_support_file(support_file)
        for g, sup in enumerate(groups):
            bad = [s.image_id for shots in sup.values() for s in shots if s.image_id in excluded]
            if bad:
                raise DatasetError(f"{support_file}: support images {bad[:3]} are test images")
            plan.append((k, g, {c: sup[c] for c in category_ids}))
    else:
        for k in cfg.shots:
            for g, seed in enumerate(cfg.seeds):
                plan.append((k, g, sample_support_group(pool, category_ids, k, seed)))
    report: dict = {"dataset": test.name, "classes": {c: test.categories[c] for c in category_ids},
                    "num_test_images": len(image_ids), "skipped": dict(test.skipped), "seeds": cfg.seeds,
                    "shots": {}, "timing": {}}
    t_detect_total = t_all = 0.0
    t_start = time.perf_counter()
    for k, g, supports in _progress(plan, len(plan), "support groups", progress):
        results, t_detect, t_register = run_group(method, test, source, supports, cfg, progress)
        stats, per_class, ev = coco_metrics(gt, results, category_ids, image_ids)
        entry = {"stats": stats, "per_class_ap": per_class, "num_detections": len(results),
                 "pr50": {c: pr_curve(ev, c) for c in category_ids},
                 "supports": {c: [{"image_id": s.image_id, "bbox_xyxy": s.box_xyxy} for s in v]
                              for c, v in supports.items()}, "detect_s": t_detect, "register_s": t_register}
        report["shots"].setdefault(k, {"groups": []})["groups"].append(entry)
        t_detect_total += t_detect
        if on_group:
            on_group(k, g, entry)
    t_all = time.perf_counter() - t_start
    for k, res in report["shots"].items():
        arr = np.array([[grp["stats"][m] for m in METRICS] for grp in res["groups"]])
        res["mean"] = dict(zip(METRICS, arr.mean(0).tolist()))
        res["std"] = dict(zip(METRICS, arr.std(0).tolist()))
        pc = np.array([[grp["per_class_ap"][c] for c in category_ids] for grp in res["groups"]])
        res["per_class_ap_mean"] = {c: float(v) for c, v in zip(category_ids, pc.mean(0))}
    n_img = max(1, len(plan) * len(image_ids))
    report["timing"] = {"total_s": t_all, "detect_s": t_detect_total, "detect_ms_per_image": 1000 * t_detect_total / n_img,
                        "overhead_ms_per_image": 1000 * (t_all - t_detect_total) / n_img}
    return report


