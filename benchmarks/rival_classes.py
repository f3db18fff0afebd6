"""Rival classes: AP, false positives and recall at 0.3 as the rival-classes rule (``airdet.classes.rivals``) is
set, on the same detections: per support group the classes are registered (3 shots), the test images detected once
with the rule off (``model.head.rival_factor=1``, every detection down to 0.05), and each (factor, IoU) applied to
those detections afterwards, as the class registry applies it; factor 0 drops a contested detection (a cross-class
NMS). The same-kind splits (``airdet bench same-kind``) give every class rivals of its kind.

    python benchmarks/rival_classes.py --bench ~/.cache/airdet/synth_default_val --groups 2 \\
        --sets samekind_crossdomain_instance samekind_indomain_instance crossdomain_instance indomain_instance

Writes rival_classes.md and .json into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from airdet.api import open_detector
from airdet.classes.rivals import contested, rival_scores
from airdet.defaults import EVAL_SCORE_THRESHOLD, SCORE_THRESHOLD
from airdet.evaluation.coco_metrics import coco_metrics
from airdet.images import load_image

import common
from common import register_group, test_set

FACTORS = (1.0, 0.0, 0.7, 0.8, 0.9, 0.95)
IOUS = (0.5, 0.7)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--sets", nargs="+", default=["samekind_crossdomain_instance", "samekind_indomain_instance"])
    ap.add_argument("--groups", type=int, default=2)
    ap.add_argument("--max-images", type=int, default=100)
    ap.add_argument("--out", type=Path, default=Path("docs/benchmarks"))
    args = ap.parse_args()
    t0 = time.perf_counter()
    det = open_detector(None, engine="onnxruntime", overrides=["model.head.rival_factor=1"])
    rows: dict[str, dict[str, list]] = {}
    for name in args.sets:
        test, source, ids, pool, gt = test_set(args.bench / name, args.max_images)
        for g in range(args.groups):
            cats = register_group(det, test, source, pool, ids, g)
            found = {iid: det.detect(load_image(test.image_path(iid)), EVAL_SCORE_THRESHOLD) for iid in sorted(test.images)}
            for factor in FACTORS:
                for iou in IOUS if factor < 1 else IOUS[:1]:
                    results = []
                    for iid, d in found.items():
                        b, s, lb = d.boxes_xyxy, d.scores, d.labels
                        keep = ~contested(b, s, lb, iou) if factor == 0 else np.ones(len(s), bool)
                        s = rival_scores(b, s, lb, factor, iou) if factor > 0 else s
                        results += [{"image_id": iid, "category_id": cats[int(c)], "score": float(v),
                                     "bbox": [float(x1), float(y1), float(x2 - x1), float(y2 - y1)]}
                                    for (x1, y1, x2, y2), v, c, k in zip(b, s, lb, keep)
                                    if k and v >= EVAL_SCORE_THRESHOLD]
                    stats, _, _ = coco_metrics(gt, results, ids, sorted(test.images))
                    at = common.at_threshold(results, gt, SCORE_THRESHOLD)
                    key = "off" if factor == 1 else f"factor {factor:g}, IoU {iou:g}"
                    rows.setdefault(name, {}).setdefault(key, []).append(
                        {"AP": stats["AP"], "AP50": stats["AP50"], "fp_per_image": at["fp_per_image"],
                         "recall": at["recall"]})
            print(json.dumps({"set": name, "group": g, "off": rows[name]["off"][-1]}), flush=True)
    cmd = (f"python benchmarks/rival_classes.py --bench {args.bench} --groups {args.groups} --max-images "
           f"{args.max_images} --sets {' '.join(args.sets)}")
    lines = ["# Rival classes: the rule's factor and IoU on the same detections", "",
             f"Measured with `{cmd}` ({time.strftime('%Y-%m-%d')}, {time.perf_counter() - t0:.0f} s): the shipped "
             f"model in its default scales, onnxruntime, 20 classes, 3 shots, mean over {args.groups} support groups; "
             "factor 0 drops a contested detection (cross-class NMS).", ""]
    for name, table in rows.items():
        lines += [f"## {name}", "", "| rule | AP | AP50 | false positives per image @0.3 | recall @0.3 |",
                  "|---|---|---|---|---|"]
        for key, runs in table.items():
            m = {k: float(np.mean([r[k] for r in runs])) for k in runs[0]}
            lines.append(f"| {key} | {m['AP']:.2f} | {m['AP50']:.2f} | {m['fp_per_image']:.2f} | "
                         f"{100 * m['recall']:.1f} % |")
        lines.append("")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "rival_classes.md").write_text("\n".join(lines))
    (args.out / "rival_classes.json").write_text(json.dumps({"command": cmd, "date": time.strftime("%Y-%m-%d"),
                                                             "rows": rows}, indent=2) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
