"""What the benchmark scripts share: a test set as ``airdet eval`` reads it, a support group registered as the
protocol draws it, a detector's false positives on a mission harvested as negatives, detections counted at one
threshold, a median timer, and base-class scenes rendered as the
trainer renders them. Scripts run from the repository root (``python benchmarks/NAME.py``) import it as a sibling."""
from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np
from PIL import Image

from airdet.classes.measures import box_iou
from airdet.defaults import SCORE_THRESHOLD
from airdet.data.dataset import load_coco
from airdet.data.support import SupportPool
from airdet.evaluation.evaluate import sample_support_group
from airdet.images import load_image


def test_set(root: Path, max_images: int) -> tuple:
    """A benchmark set as ``airdet eval`` reads it: (test images (the first ``max_images``), support source,
    category ids, support pool, COCO ground truth)."""
    test = load_coco(root / "test" / "instances.json")
    test = test.subset(set(sorted(test.images)[:max_images]), name=test.name)
    source = load_coco(root / "supports" / "instances.json")
    ids = sorted(test.categories)
    return test, source, ids, SupportPool(source, ids), test.to_coco_dict()


def register_group(det, test, source, pool, ids: list[int], group: int, shots: int = 3) -> list[int]:
    """Make support group ``group`` (the protocol's draw at ``shots``) the detector's classes, in place of any it
    had: the category ids in label order."""
    for name in list(det.classes):
        det.remove_class(name)
    cats = []
    for c, drawn in sample_support_group(pool, ids, shots, group).items():
        det.add_class(test.categories[c], [load_image(source.image_path(s.image_id)) for s in drawn],
                      [s.box_xyxy for s in drawn])
        cats.append(c)
    return cats


def harvest(det, mission, mission_ids: list[int], k: int) -> tuple[dict[str, tuple[list, list]], int]:
    """The registered classes over the mission images: ({class: (images, boxes) of its top ``k`` detections at the
    default threshold, every one a false positive}, the number of such detections)."""
    found: dict[str, list] = {}
    for iid in mission_ids:
        d = det.detect(load_image(mission.image_path(iid)), SCORE_THRESHOLD)
        for box, score, name in zip(d.boxes_xyxy, d.scores, d.names):
            found.setdefault(name, []).append((float(score), iid, box.tolist()))
    negatives = {}
    for name, hits in found.items():
        top = sorted(hits, key=lambda h: -h[0])[:k]
        negatives[name] = ([load_image(mission.image_path(i)) for _, i, _ in top], [b for _, _, b in top])
    return negatives, sum(map(len, found.values()))


def at_threshold(results: list[dict], gt: dict, t: float) -> dict:
    """False positives per image, recall and precision of the detections scoring >= t (greedy matching by score,
    IoU >= 0.5 with an unmatched ground-truth box of the same class), and precision per class."""
    by_image: dict[int, list] = {}
    for a in gt["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    tp = fp = 0
    per_class: dict[int, list[int]] = {}
    for image in gt["images"]:
        iid = image["id"]
        dets = sorted((r for r in results if r["image_id"] == iid and r["score"] >= t), key=lambda r: -r["score"])
        used = set()
        for r in dets:
            x, y, w, h = r["bbox"]
            cands = [(j, a) for j, a in enumerate(by_image.get(iid, []))
                     if a["category_id"] == r["category_id"] and j not in used]
            hit = None
            if cands:
                g = np.array([[a["bbox"][0], a["bbox"][1], a["bbox"][0] + a["bbox"][2], a["bbox"][1] + a["bbox"][3]]
                              for _, a in cands], np.float32)
                ious = box_iou(np.array([[x, y, x + w, y + h]], np.float32), g)[0]
                if ious.max() >= 0.5:
                    hit = cands[int(ious.argmax())][0]
            c = per_class.setdefault(r["category_id"], [0, 0])
            if hit is None:
                fp += 1
                c[1] += 1
            else:
                used.add(hit)
                tp += 1
                c[0] += 1
    n_gt = len(gt["annotations"])
    precisions = [a / (a + b) for a, b in per_class.values() if a + b]
    gt_of: dict[int, int] = {}
    for a in gt["annotations"]:
        gt_of[a["category_id"]] = gt_of.get(a["category_id"], 0) + 1
    f1s = [2 * per_class.get(c, [0, 0])[0] / max(2 * per_class.get(c, [0, 0])[0] + per_class.get(c, [0, 0])[1]
                                                 + (n - per_class.get(c, [0, 0])[0]), 1) for c, n in gt_of.items()]
    return {"fp_per_image": fp / max(len(gt["images"]), 1), "recall": tp / max(n_gt, 1),
            "precision": tp / max(tp + fp, 1), "precision_std_over_classes": float(np.std(precisions)),
            "f1": 2 * tp / max(2 * tp + fp + (n_gt - tp), 1), "f1_mean_over_classes": float(np.mean(f1s))}


def timed(fn, repeats: int) -> float:
    """Median ms of ``repeats`` calls after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


def render_calibration(bench: Path, out: Path, count: int, seed: int = 12345) -> list[Path]:
    """``count`` query scenes of the base classes as the trainer renders them (its generator, another seed)."""
    out.mkdir(parents=True, exist_ok=True)
    from airdet.synth.synthetic import SyntheticEpisodes

    episodes = SyntheticEpisodes(bench, shots=1, ways=2, seed=seed)
    files = []
    for i in range(count):
        path = out / f"{i:04d}.png"
        if not path.is_file():
            scene, *_ = episodes.query_scene(i * 7919 % len(episodes.assets), np.random.default_rng([seed, i]))
            Image.fromarray(scene).save(path)
        files.append(path)
    return files
