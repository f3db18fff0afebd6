"""Which rule should negatives apply? One engine pass per support group with the harvested negatives as
pseudo-classes (``common.harvest``: the detector's top false positives on mission images), then every rule applied to the same raw output:

- ``drop m``: a detection goes when an overlapping negative of its class scores at least its score + m (m < 0: a
  negative a hair below the class drops it too; near 1 scores saturate);
- ``logit d``: it goes when the negative's logit is at least its own minus d (``suppress_by_negatives`` with
  margin d and no offsets; near 1 scores saturate: a one-shot negative of the very region scores 0.9977 against
  the class's 0.998, 0.14 below in logits);
- ``shipped``: ``suppress_by_negatives`` as detection applies it: logits, each negative's offset (its shortfall
  on the region it was marked on as ``negative_offset`` makes it up: in full to 1 logit where the negative
  saturates on its region, to ``NEGATIVE_MAX_OFFSET`` where not) and ``NEGATIVE_LOGIT_MARGIN``; ``offset c``:
  the same with those offsets capped at c (0.25: the cap for every negative before the saturation rule);
- ``ratio``: its score becomes s * s / (s + n) where such a negative scores n > s (kept, lower);
- ``subtract``: its score becomes max(s - (n - s), 0) where n > s.

    python benchmarks/negative_rules.py --bench ~/.cache/airdet/synth_default_val --groups 2 --out docs/benchmarks
    python benchmarks/negative_rules.py ... --checkpoint RUN.safetensors --set-config model.proposals=shared
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from airdet.api import open_detector
from airdet.data.dataset import load_coco
from airdet.defaults import NEGATIVE_IOU, SCORE_THRESHOLD
from airdet.evaluation.coco_metrics import coco_metrics
from airdet.evaluation.evaluate import sample_support_group
from airdet.images import load_image
from airdet.classes.measures import box_iou
from airdet.classes.negatives import suppress_by_negatives

import common
from common import harvest, test_set

RULES = [("shipped", 0.0), ("offset", 0.0), ("offset", 0.25), ("offset", 0.5), ("drop", 0.1), ("drop", 0.0),
         ("logit", 0.1), ("logit", 0.25), ("logit", 0.5), ("ratio", 0.0), ("subtract", 0.0)]


def apply_rule(rule: tuple[str, float], boxes, scores, labels, n_classes: int, guards, offsets) -> tuple:
    """One rule on one image's raw output -> (boxes, scores, labels) of the classes."""
    real = labels < n_classes
    b, s, lb = boxes[real], scores[real].astype(np.float64), labels[real]
    neg = ~real
    if neg.any() and len(b):
        g = guards[labels[neg] - n_classes]
        applies = (g[None, :] == -1) | (g[None, :] == lb[:, None])
        over = applies & (box_iou(b, boxes[neg]) >= NEGATIVE_IOU)
        n = np.where(over, scores[neg][None, :], 0.0).max(1)
        kind, m = rule
        if kind in ("shipped", "offset"):
            cap = {} if kind == "shipped" else {"max_offset": m}
            keep = suppress_by_negatives(boxes, scores, labels, n_classes, guards, offsets=offsets, **cap)[real]
            b, s, lb = b[keep], s[keep], lb[keep]
        elif kind == "logit":
            keep = suppress_by_negatives(boxes, scores, labels, n_classes, guards, margin=m)[real]
            b, s, lb = b[keep], s[keep], lb[keep]
        elif kind == "drop":
            keep = ~(over.any(1) & (n >= s + m))
            b, s, lb = b[keep], s[keep], lb[keep]
        elif kind == "ratio":
            s = np.where(n > s, s * s / (s + n), s)
        else:
            s = np.where(n > s, np.maximum(s - (n - s), 0.0), s)
    return b, s, lb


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
    ms: tuple[list[float], list[float]] = ([], [])  # per group: ms per image of the classes' run, the negatives'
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
        raw, spent = {}, {"classes": 0.0, "negatives": 0.0}
        for iid in sorted(test.images):
            image = load_image(test.image_path(iid))
            t1 = time.perf_counter()
            out = det.run([image], dset.prototypes, 0.05)[0]
            t2 = time.perf_counter()
            neg = (det.run([image], dset.negatives, 0.05)[0] if dset.negatives is not None
                   else (np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64)))
            spent["classes"] += t2 - t1
            spent["negatives"] += time.perf_counter() - t2
            n = len(dset.names)
            raw[iid] = tuple(np.concatenate([a, b + (n if j == 2 else 0)]) for j, (a, b) in enumerate(zip(out, neg)))
        ms[0].append(1000 * spent["classes"] / len(raw))
        ms[1].append(1000 * spent["negatives"] / len(raw))
        counts.append(sum(v for k, v in det.negative_counts().items()))
        for rule in [("none", 0.0), *RULES]:
            results = []
            for iid, (boxes, scores, labels) in raw.items():
                if rule[0] == "none":
                    keep = labels < len(dset.names)
                    b, s, lb = boxes[keep], scores[keep], labels[keep]
                else:
                    b, s, lb = apply_rule(rule, boxes, scores, labels, len(dset.names), dset.guards, dset.offsets)
                for box, score, label in zip(b, s, lb):
                    if score >= 0.05:
                        x1, y1, x2, y2 = (float(v) for v in box)
                        results.append({"image_id": iid, "category_id": names[int(label)],
                                        "bbox": [x1, y1, x2 - x1, y2 - y1], "score": float(score)})
            stats, _, _ = coco_metrics(gt, results, ids, sorted(test.images))
            key = f"{rule[0]} {rule[1]:g}" if rule[0] in ("drop", "logit", "offset") else rule[0]
            table.setdefault(key, []).append({"AP": stats["AP"], **common.at_threshold(results, gt, SCORE_THRESHOLD)})
        print(json.dumps({"group": g, **{k: v[-1] for k, v in table.items()}}), flush=True)
    cmd = (f"python benchmarks/negative_rules.py --bench {args.bench} --set {args.set} --groups {args.groups} "
           f"--max-images {args.max_images} --mission-images {args.mission_images} --negatives {args.negatives}"
           + (f" --checkpoint {args.checkpoint}" if args.checkpoint else "")
           + "".join(f" --set-config {o}" for o in args.set_config))
    lines = [f"# Rules for negatives: {args.set}", "",
             f"Measured with `{cmd}` ({time.strftime('%Y-%m-%d')}, {time.perf_counter() - t0:.0f} s): "
             f"{args.checkpoint.name if args.checkpoint else 'the shipped model'}, 20 classes, 3 shots, up to "
             f"{args.negatives} negatives per class from {len(mission_ids)} "
             f"mission images; mean over {args.groups} groups. 'none': the negatives run but are ignored (the "
             "classes' own detections, as without negatives: the negatives run apart). The classes' run took "
             f"{np.mean(ms[0]):.0f} ms per image, the negatives' run ({np.mean(counts):.0f} negatives) "
             f"{np.mean(ms[1]):.0f} ms more (one thread).", "",
             "| rule | AP | false positives per image @0.3 | recall @0.3 | precision @0.3 | F1 @0.3 |",
             "|---|---|---|---|---|---|"]
    for key, rows in table.items():
        m = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
        lines.append(f"| {key} | {m['AP']:.2f} | {m['fp_per_image']:.2f} | {100 * m['recall']:.1f} % | "
                     f"{100 * m['precision']:.1f} % | {100 * m['f1']:.1f} % |")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"negative_rules_{args.set}.md").write_text("\n".join(lines) + "\n")
    (args.out / f"negative_rules_{args.set}.json").write_text(json.dumps(
        {"command": cmd, "date": time.strftime("%Y-%m-%d"), "ms_per_image_classes": ms[0],
         "ms_per_image_negatives": ms[1], "negatives": counts, "rules": table}, indent=2) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
