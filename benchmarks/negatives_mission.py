"""Negatives on a simulated mission: what marking false positives wrong does to the test sets.

For each support group (the protocol's groups, 3 shots), the test set's classes are registered and run over the
"mission": the validation split's images, which hold none of them, so every detection there at the default
threshold is a false positive. The top ``--negatives`` of each class (by score) become its negatives, as an
operator marking them wrong in the console would make them. Then the test images are scored with and without them:
COCO AP (every detection down to 0.05, as ``airdet eval``), and at the default threshold 0.3 false positives per
image, recall and precision.

    python benchmarks/negatives_mission.py --bench ~/.cache/airdet/synth_default_val --set indomain_instance \\
        --engine onnxruntime --out docs/benchmarks

Writes negatives_mission_SET.json and .md into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from airdet.api import open_detector
from airdet.data.dataset import load_coco
from airdet.data.support import SupportPool
from airdet.defaults import SCORE_THRESHOLD
from airdet.engine.coco_metrics import coco_metrics
from airdet.engine.evaluate import EvalConfig, run_group, sample_support_group
from airdet.images import load_image
from airdet.registry import box_iou


class WithNegatives:
    """A detector whose classes get their harvested negatives as they are registered (``run_group`` registers)."""

    def __init__(self, det, negatives: dict[str, tuple[list, list]]) -> None:
        self.det, self.negatives = det, negatives

    @property
    def classes(self) -> list[str]:
        return self.det.classes

    def add_class(self, name, images, boxes, replace=False) -> None:
        self.det.add_class(name, images, boxes, replace=replace)
        if name in self.negatives:
            self.det.add_negatives(name, *self.negatives[name])

    def remove_class(self, name) -> None:
        self.det.remove_class(name)

    def detect(self, image, score_threshold=SCORE_THRESHOLD):
        return self.det.detect(image, score_threshold)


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True, help="a built benchmark with a validation split")
    ap.add_argument("--set", default="indomain_instance", help="the test set (the validation split is the mission)")
    ap.add_argument("--checkpoint", default=None, help="default: the shipped airdet_lite0")
    ap.add_argument("--engine", default="onnxruntime")
    ap.add_argument("--shots", type=int, default=3)
    ap.add_argument("--groups", type=int, default=5)
    ap.add_argument("--max-images", type=int, default=100)
    ap.add_argument("--mission-images", type=int, default=60)
    ap.add_argument("--negatives", type=int, default=3, help="negatives per class, the top false positives")
    ap.add_argument("--out", type=Path, default=Path("docs/benchmarks"))
    args = ap.parse_args()
    t_start = time.perf_counter()
    test, source, ids, pool, gt = test_set(args.bench / args.set, args.max_images)
    mission_root = args.bench / "val_indomain_instance" / "test"  # the validation split (its classes are no test set's)
    mission = load_coco(mission_root / "instances.json")
    mission_ids = sorted(mission.images)[: args.mission_images]
    det = open_detector(args.checkpoint, engine=args.engine)
    cfg = EvalConfig(shots=[args.shots], seeds=list(range(args.groups)))
    rows = []
    for g in range(args.groups):
        supports = sample_support_group(pool, ids, args.shots, g)
        # the mission: register, detect, harvest the top false positives of each class
        for name in list(det.classes):
            det.remove_class(name)
        for c, shots in supports.items():
            det.add_class(test.categories[c], [load_image(source.image_path(s.image_id)) for s in shots],
                          [s.box_xyxy for s in shots])
        negatives, found = harvest(det, mission, mission_ids, args.negatives)
        row = {"group": g, "mission_fp_per_image": found / len(mission_ids),
               "negatives": sum(len(v[1]) for v in negatives.values())}
        for label, method in (("before", det), ("after", WithNegatives(det, negatives))):
            results, t_detect, _ = run_group(method, test, source, supports, cfg)
            stats, _, _ = coco_metrics(gt, results, ids, sorted(test.images))
            row[label] = {"AP": stats["AP"], "AP50": stats["AP50"], **at_threshold(results, gt, SCORE_THRESHOLD),
                          "ms_per_image": 1000 * t_detect / len(test.images)}
            if label == "after":
                # the false positives at the recall the model had without negatives: the highest threshold that
                # reaches it (negatives lower some true detections' competitors and some true detections)
                want = row["before"]["recall"]
                for t in np.arange(SCORE_THRESHOLD, 0.049, -0.01):
                    m = at_threshold(results, gt, float(t))
                    if m["recall"] >= want:
                        break
                row[label]["equal_recall_threshold"] = float(t)
                row[label]["fp_per_image_at_equal_recall"] = m["fp_per_image"]
        rows.append(row)
        print(json.dumps(row), flush=True)
    summary = {}
    for label in ("before", "after"):
        summary[label] = {k: [float(np.mean([r[label][k] for r in rows])), float(np.std([r[label][k] for r in rows]))]
                          for k in rows[0][label]}
    eq = summary["after"]
    extra = (f"At the recall the model has without negatives (a threshold of {eq['equal_recall_threshold'][0]:.2f} "
             f"on average instead of {SCORE_THRESHOLD}), {eq['fp_per_image_at_equal_recall'][0]:.2f} ± "
             f"{eq['fp_per_image_at_equal_recall'][1]:.2f} false positives per image against "
             f"{summary['before']['fp_per_image'][0]:.2f}.")
    cmd = (f"python benchmarks/negatives_mission.py --bench {args.bench} --set {args.set} --engine {args.engine} "
           f"--groups {args.groups} --max-images {args.max_images} --mission-images {args.mission_images} "
           f"--negatives {args.negatives}" + (f" --checkpoint {args.checkpoint}" if args.checkpoint else ""))
    result = {"date": time.strftime("%Y-%m-%d"), "command": cmd, "model": det.model_name, "set": args.set,
              "shots": args.shots, "groups": rows, "summary": summary,
              "wall_s": round(time.perf_counter() - t_start, 1)}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"negatives_mission_{args.set}.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"# Negatives on a simulated mission: {args.set}", "",
             f"Measured with `{cmd}` ({result['date']}, {result['wall_s']:.0f} s): {det.model_name}, "
             f"{len(ids)} classes, {args.shots} shots, {args.groups} support groups, {len(test.images)} test images; "
             f"the mission: {len(mission_ids)} validation images, up to {args.negatives} negatives per class. "
             "Mean ± std over groups.", "",
             "| | AP | AP50 | false positives per image @0.3 | recall @0.3 | precision @0.3 | F1 @0.3 | "
             "std of precision over classes | ms per image |", "|---|---|---|---|---|---|---|---|---|"]
    for label in ("before", "after"):
        s = summary[label]
        lines.append(f"| {label} | " + " | ".join(
            f"{s[k][0]:.2f} ± {s[k][1]:.2f}" if k in ("AP", "AP50", "fp_per_image", "ms_per_image")
            else f"{100 * s[k][0]:.1f} %" for k in ("AP", "AP50", "fp_per_image", "recall", "precision", "f1",
                                                   "precision_std_over_classes", "ms_per_image")) + " |")
    lines += ["", extra]
    (args.out / f"negatives_mission_{args.set}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
