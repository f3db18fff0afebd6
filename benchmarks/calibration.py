"""Calibrated scores: does one threshold keep a similar precision for every class?

For each support group (3 shots) the test set's classes are registered and the test images scored twice: with the
model's own scores and with per-class calibrated ones (``ClassRegistry.calibrate``: each class's own shots, left
out one at a time, against its negatives and other classes' shots). COCO AP is per class and cannot change (the
map is monotone within a class); at the default threshold 0.3: the spread of precision over classes (the target),
mean F1 over classes, precision, recall and false positives per image.

    python benchmarks/calibration.py --bench ~/.cache/airdet/synth_default_val --set indomain_instance \\
        --groups 3 --out docs/benchmarks

Writes calibration_SET.json and .md into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from airdet.api import open_detector
from airdet.defaults import SCORE_THRESHOLD
from airdet.evaluation.coco_metrics import coco_metrics
from airdet.evaluation.evaluate import EvalConfig, run_group, sample_support_group

from common import at_threshold, test_set


class Calibrated:
    """The detector with calibrated scores, calibrating once every class of the group is registered."""

    def __init__(self, det) -> None:
        self.det, self.calibrate_s = det, 0.0

    @property
    def classes(self) -> list[str]:
        return self.det.classes

    def add_class(self, name, images, boxes, replace=False) -> None:
        self.det.add_class(name, images, boxes, replace=replace)

    def remove_class(self, name) -> None:
        self.det.remove_class(name)

    def detect(self, image, score_threshold=SCORE_THRESHOLD):
        if not self.det.calibrated_scores:
            t0 = time.perf_counter()
            self.det.set_calibrated_scores(True)
            self.calibrate_s = time.perf_counter() - t0
        return self.det.detect(image, score_threshold)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--set", default="indomain_instance")
    ap.add_argument("--checkpoint", default=None, help="default: the shipped airdet_lite0")
    ap.add_argument("--engine", default="onnxruntime")
    ap.add_argument("--shots", type=int, default=3)
    ap.add_argument("--groups", type=int, default=3)
    ap.add_argument("--max-images", type=int, default=100)
    ap.add_argument("--out", type=Path, default=Path("docs/benchmarks"))
    args = ap.parse_args()
    t_start = time.perf_counter()
    test, source, ids, pool, gt = test_set(args.bench / args.set, args.max_images)
    det = open_detector(args.checkpoint, engine=args.engine)
    cfg = EvalConfig(shots=[args.shots], seeds=list(range(args.groups)))
    rows = []
    for g in range(args.groups):
        supports = sample_support_group(pool, ids, args.shots, g)
        row = {"group": g}
        for label in ("raw", "calibrated"):
            det.set_calibrated_scores(False)
            for e in det.class_entries():
                det.remove_class(e.name)
            method = Calibrated(det) if label == "calibrated" else det
            results, t_detect, _ = run_group(method, test, source, supports, cfg)
            stats, _, _ = coco_metrics(gt, results, ids, sorted(test.images))
            row[label] = {"AP": stats["AP"], **at_threshold(results, gt, SCORE_THRESHOLD),
                          "ms_per_image": 1000 * t_detect / len(test.images)}
            if label == "calibrated":
                row[label]["calibrate_s"] = method.calibrate_s
                row["shifts"] = {e.name: e.calibration for e in det.class_entries()}
        rows.append(row)
        print(json.dumps(row), flush=True)
    det.set_calibrated_scores(False)
    keys = [k for k in rows[0]["calibrated"] if k in rows[0]["raw"]]
    summary = {label: {k: [float(np.mean([r[label][k] for r in rows])), float(np.std([r[label][k] for r in rows]))]
                       for k in keys} for label in ("raw", "calibrated")}
    cmd = (f"python benchmarks/calibration.py --bench {args.bench} --set {args.set} --engine {args.engine} "
           f"--groups {args.groups} --max-images {args.max_images}"
           + (f" --checkpoint {args.checkpoint}" if args.checkpoint else ""))
    result = {"date": time.strftime("%Y-%m-%d"), "command": cmd, "model": det.model_name, "set": args.set,
              "groups": rows, "summary": summary, "wall_s": round(time.perf_counter() - t_start, 1)}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"calibration_{args.set}.json").write_text(json.dumps(result, indent=2) + "\n")
    cal_s = float(np.mean([r["calibrated"]["calibrate_s"] for r in rows]))
    lines = [f"# Calibrated scores: {args.set}", "",
             f"Measured with `{cmd}` ({result['date']}, {result['wall_s']:.0f} s): {det.model_name}, {len(ids)} "
             f"classes, {args.shots} shots, {args.groups} support groups, {len(test.images)} test images. Mean ± std "
             f"over groups; calibrating the {len(ids)} classes took {cal_s:.0f} s.", "",
             "| scores | AP | std of precision over classes @0.3 | mean F1 over classes @0.3 | precision @0.3 | "
             "recall @0.3 | false positives per image @0.3 |", "|---|---|---|---|---|---|---|"]
    for label in ("raw", "calibrated"):
        s = summary[label]
        lines.append(f"| {label} | {s['AP'][0]:.2f} ± {s['AP'][1]:.2f} | "
                     + " | ".join(f"{100 * s[k][0]:.1f} ± {100 * s[k][1]:.1f} %" for k in
                                  ("precision_std_over_classes", "f1_mean_over_classes", "precision", "recall"))
                     + f" | {s['fp_per_image'][0]:.2f} ± {s['fp_per_image'][1]:.2f} |")
    (args.out / f"calibration_{args.set}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
