"""Negatives on the benchmark, as detection applies them: one pass per support group with and without the
harvested negatives (``common.harvest``: the detector's top false positives on mission images, each added with
``add_negatives`` as an operator marks it wrong), the negatives scored on the classes' own detections in the same
engine call (``airdet.classes.negatives``), and the same with a stricter rule (a negative must beat the class by d
more logits: ``negatives +d``; ``+0`` is the shipped rule). Reports AP, false positives per image, recall,
precision and F1 at the default threshold, and the ms per image of the two passes (the negatives' cost). The
shipped model runs at one query scale, so the raw per-scale run is what detection does.

    python benchmarks/negative_rules.py --bench ~/.cache/airdet/synth_default_val --groups 3 --out docs/benchmarks
    python benchmarks/negative_rules.py ... --checkpoint RUN.safetensors --set-config model.proposals=shared

The rules compared before negatives were scored on the detections (a pass of their own, eleven ways to compare a
negative's box with the class's) are in docs/experiments.md; that script stands at commit 96f297a.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from airdet.api import open_detector
from airdet.classes.negatives import negative_inputs, negatives_win
from airdet.data.dataset import load_coco
from airdet.defaults import SCORE_THRESHOLD
from airdet.evaluation.coco_metrics import coco_metrics
from airdet.evaluation.evaluate import sample_support_group
from airdet.images import load_image

import common
from common import harvest, test_set

STRICTER = (0.0, 0.5, 1.0, 2.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--set", default="indomain_instance")
    ap.add_argument("--groups", type=int, default=2)
    ap.add_argument("--max-images", type=int, default=100)
    ap.add_argument("--mission-images", type=int, default=60)
    ap.add_argument("--negatives", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("docs/benchmarks"))
    ap.add_argument("--checkpoint", type=Path, default=None, help="default: the shipped airdet_lite0")
    ap.add_argument("--set-config", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for --checkpoint (repeatable)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    test, source, ids, pool, gt = test_set(args.bench / args.set, args.max_images)
    mission_root = args.bench / "val_indomain_instance" / "test"
    mission = load_coco(mission_root / "instances.json")
    mission_ids = sorted(mission.images)[: args.mission_images]
    det = open_detector(args.checkpoint, engine="onnxruntime", overrides=args.set_config or None)
    table: dict[str, list[dict]] = {}
    ms: tuple[list[float], list[float]] = ([], [])  # per group: ms per image without negatives, with them
    counts: list[int] = []  # per group: negatives registered
    for g in range(args.groups):
        for name in list(det.classes):
            det.remove_class(name)
        supports = sample_support_group(pool, ids, 3, g)
        names = {}
        for c, shots in supports.items():
            det.add_class(test.categories[c], [load_image(source.image_path(s.image_id)) for s in shots],
                          [s.box_xyxy for s in shots])
            names[len(names)] = c
        negatives, _ = harvest(det, mission, mission_ids, args.negatives)
        for name, (images, boxes) in negatives.items():
            det.add_negatives(name, images, boxes)
        dset = det.detection_set()
        inputs = negative_inputs(dset)
        # "negatives +d": a negative must beat the class by d more logits than the shipped rule asks (d = 0 is the
        # shipped rule): one pass gives every d, the negatives' and the classes' logits read beside each detection
        arms: dict[str, list] = {"none": [], **{f"negatives +{d:g}": [] for d in STRICTER}}
        spent = {"none": 0.0, "negatives": 0.0}

        def add(arm, b, s, lb):
            arms[arm] += [{"image_id": iid, "category_id": names[int(label)],
                           "bbox": [float(x1), float(y1), float(x2 - x1), float(y2 - y1)], "score": float(score)}
                          for (x1, y1, x2, y2), score, label in zip(b, s, lb)]
        for iid in sorted(test.images):
            image = load_image(test.image_path(iid))
            t1 = time.perf_counter()
            add("none", *det.run_at([image], dset.prototypes, 0.05)[0])
            t2 = time.perf_counter()
            b, s, lb, neg, own = det._run_at([image], dset.prototypes, 0.05, None, inputs)[0]
            spent["none"] += t2 - t1
            spent["negatives"] += time.perf_counter() - t2
            for d in STRICTER:
                keep = ~negatives_win(neg - d, own)
                add(f"negatives +{d:g}", b[keep], s[keep], lb[keep])
        ms[0].append(1000 * spent["none"] / len(test.images))
        ms[1].append(1000 * spent["negatives"] / len(test.images))
        counts.append(sum(v for k, v in det.negative_counts().items()))
        for arm, results in arms.items():
            stats, _, _ = coco_metrics(gt, results, ids, sorted(test.images))
            table.setdefault(arm, []).append({"AP": stats["AP"], **common.at_threshold(results, gt, SCORE_THRESHOLD)})
        print(json.dumps({"group": g, **{k: v[-1] for k, v in table.items()}}), flush=True)
    cmd = (f"python benchmarks/negative_rules.py --bench {args.bench} --set {args.set} --groups {args.groups} "
           f"--max-images {args.max_images} --mission-images {args.mission_images} --negatives {args.negatives}"
           + (f" --checkpoint {args.checkpoint}" if args.checkpoint else "")
           + "".join(f" --set-config {o}" for o in args.set_config))
    lines = [f"# Negatives on the benchmark: {args.set}", "",
             f"Measured with `{cmd}` ({time.strftime('%Y-%m-%d')}, {time.perf_counter() - t0:.0f} s): "
             f"{args.checkpoint.name if args.checkpoint else 'the shipped model'}, 20 classes, 3 shots, up to "
             f"{args.negatives} negatives per class from {len(mission_ids)} mission images ({np.mean(counts):.0f} "
             f"negatives on average); mean over {args.groups} groups. ms per image (one thread, beside other work "
             f"unless the machine was idle): {np.mean(ms[0]):.0f} without negatives, {np.mean(ms[1]):.0f} with them "
             f"({np.mean(ms[1]) / max(np.mean(ms[0]), 1e-9):.2f}x).", "",
             "| negatives | AP | false positives per image @0.3 | recall @0.3 | precision @0.3 | F1 @0.3 |",
             "|---|---|---|---|---|---|"]
    for key, rows in table.items():
        m = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
        lines.append(f"| {key} | {m['AP']:.2f} | {m['fp_per_image']:.2f} | {100 * m['recall']:.1f} % | "
                     f"{100 * m['precision']:.1f} % | {100 * m['f1']:.1f} % |")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"negative_rules_{args.set}.md").write_text("\n".join(lines) + "\n")
    (args.out / f"negative_rules_{args.set}.json").write_text(json.dumps(
        {"command": cmd, "date": time.strftime("%Y-%m-%d"), "ms_per_image_without": ms[0],
         "ms_per_image_with": ms[1], "negatives": counts, "arms": table}, indent=2) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
