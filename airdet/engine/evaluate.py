"""The paper's protocol: N-way K-shot detection of the evaluated (novel) classes, supports sampled under G seeds
from a pool disjoint from the test images, pycocotools' COCOeval per group, then mean +/- std over groups.

Works with anything that has ``add_class(name, images, boxes)``, ``remove_class(name)``, ``classes`` and
``detect(image, score_threshold) -> Detections``: the AirDet ``Detector`` and the classical baselines alike.
"""
from __future__ import annotations

import contextlib
import io
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from ..data.dataset import DatasetError, DetectionDataset
from ..data.support import SupportPool, SupportShot
from ..io import atomic_write_bytes, load_image
from ..structures import Detections

METRICS = ("AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100", "ARs", "ARm", "ARl")


class FewShotMethod(Protocol):
    classes: list[str]

    def add_class(self, name: str, images: list, boxes: list, replace: bool = False) -> None: ...

    def remove_class(self, name: str) -> None: ...

    def detect(self, image, score_threshold: float = 0.3) -> Detections: ...


@dataclass
class EvalConfig:
    """Args of ``evaluate``: the shots to test, the G support-group seeds, and post-processing."""

    shots: list[int] = field(default_factory=lambda: [1, 2, 3, 5])
    seeds: list[int] = field(default_factory=lambda: list(range(5)))
    score_threshold: float = 0.05
    max_dets: int = 100
    min_support_area: float = 0.0


def coco_metrics(gt: dict, results: list[dict], category_ids: list[int], image_ids: list[int]
                 ) -> tuple[dict[str, float], dict[int, float], object]:
    """COCOeval (bbox) restricted to the given classes and images.

    Returns:
        (the 12 summary metrics in percent, per-class AP in percent, the COCOeval object for PR curves).
        With no detections at all, every metric is 0.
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
    return stats, per_class_ap(ev), ev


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


def load_support_file(path: str | Path) -> tuple[int, list[dict[int, list[SupportShot]]]]:
    """A published support set: ``{"shots": K, "groups": [{"<category_id>": [{"image_id", "bbox_xyxy"}, ...]}]}``."""
    data = json.loads(Path(path).read_text())
    try:
        groups = [{int(c): [SupportShot(int(s["image_id"]), [float(v) for v in s["bbox_xyxy"]]) for s in shots]
                   for c, shots in g.items()} for g in data["groups"]]
        return int(data["shots"]), groups
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{path} is not a support file ({e}); see airdet.engine.evaluate.load_support_file") from e


def _progress(iterable, total: int, desc: str, enabled: bool):
    if not enabled:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, leave=False, dynamic_ncols=True)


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
                rng = np.random.default_rng([seed, k])
                plan.append((k, g, {c: pool.sample(c, k, rng) for c in category_ids}))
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


def report_markdown(report: dict, title: str = "Few-shot evaluation") -> str:
    """Mean +/- std over groups per shot count, then per-class AP."""
    lines = [f"# {title}", "", f"Dataset `{report['dataset']}`, {report['num_test_images']} test images, "
             f"{len(report['classes'])} classes, {len(report['seeds'])} support groups per shot count.", ""]
    if report["skipped"]:
        lines += ["Skipped while loading: " + ", ".join(f"{n} {r}" for r, n in report["skipped"].items()), ""]
    cols = ("AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100")
    lines += ["| shots | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for k, res in sorted(report["shots"].items(), key=lambda kv: int(kv[0])):
        lines.append(f"| {k} | " + " | ".join(f"{res['mean'][m]:.2f} ± {res['std'][m]:.2f}" for m in cols) + " |")
    lines += ["", "Per-class AP (mean over groups):", "", "| class | " + " | ".join(
        f"{k}-shot" for k in sorted(report["shots"], key=int)) + " |", "|---|" + "---|" * len(report["shots"])]
    for c, name in report["classes"].items():
        lines.append(f"| {name} | " + " | ".join(f"{report['shots'][k]['per_class_ap_mean'][c]:.2f}"
                                                  for k in sorted(report["shots"], key=int)) + " |")
    t = report["timing"]
    lines += ["", f"Detection {t['detect_ms_per_image']:.1f} ms per image; evaluator overhead "
              f"{t['overhead_ms_per_image']:.1f} ms per image (loading, registering supports, COCOeval)."]
    return "\n".join(lines) + "\n"


def plot_ap_vs_shots(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = sorted(report["shots"], key=int)
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    for m in ("AP", "AP50"):
        mean = [report["shots"][k]["mean"][m] for k in ks]
        std = [report["shots"][k]["std"][m] for k in ks]
        ax.errorbar([int(k) for k in ks], mean, yerr=std, marker="o", capsize=3, label=m)
    ax.set_xlabel("shots (K)")
    ax.set_ylabel("novel-class metric (%)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_pr_curves(report: dict, path: Path) -> None:
    """Precision-recall at IoU 0.5 per class, averaged over the groups of the largest shot count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = max(report["shots"], key=int)
    groups = report["shots"][k]["groups"]
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    recall = np.linspace(0, 1, 101)
    for c, name in report["classes"].items():
        ax.plot(recall, np.mean([g["pr50"][c] for g in groups], axis=0), label=name)
    ax.set_title(f"{k}-shot, mean of {len(groups)} groups", fontsize=8)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision (IoU 0.5)")
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(report: dict, out_dir: str | Path, title: str = "Few-shot evaluation") -> list[Path]:
    """report.json, report.md and ap_vs_shots.png under out_dir (each written atomically)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "report.json", json.dumps(report, indent=2, default=str).encode())
    atomic_write_bytes(out / "report.md", report_markdown(report, title).encode())
    paths = [out / "report.json", out / "report.md"]
    if report["shots"]:
        plot_ap_vs_shots(report, out / "ap_vs_shots.png")
        plot_pr_curves(report, out / "pr_curves.png")
        paths += [out / "ap_vs_shots.png", out / "pr_curves.png"]
    return paths
