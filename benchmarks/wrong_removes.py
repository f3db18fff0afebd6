"""Does "wrong" remove the box it marks? The demo set's classes registered from their first 3 shots; every false
box >= the threshold on the demo scenes (no ground-truth box of its class at IoU >= 0.5) is marked wrong alone,
as an operator does (``add_negatives(class, [its frame], [its exact box])``), on a fresh copy of the classes; the
frame is then detected again. A marked box counts as removed when no detection of its class overlaps it at IoU >=
``NEGATIVE_IOU``. Also reported: the true detections (IoU >= 0.5 with a ground-truth box of their class) the
negative took with it on its own frame and on the other frames, and the frame's cost with one negative.

    python benchmarks/wrong_removes.py --engine onnxruntime --out docs/benchmarks
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from airdet.api import open_detector
from airdet.classes.measures import box_iou
from airdet.data.dataset import load_coco
from airdet.defaults import NEGATIVE_IOU, SCORE_THRESHOLD
from airdet.images import load_image
from airdet.pretrained import DEMO_SET

SIZES = [("small (< 32 px)", 0, 32), ("medium (32-96 px)", 32, 96), ("large (>= 96 px)", 96, 1e9)]


def true_mask(boxes: np.ndarray, labels: np.ndarray, gt: dict[int, np.ndarray]) -> np.ndarray:
    """[D] whether each detection matches a ground-truth box of its class (IoU >= 0.5)."""
    out = np.zeros(len(boxes), bool)
    for i, (b, c) in enumerate(zip(boxes, labels)):
        g = gt.get(int(c))
        out[i] = g is not None and len(g) and box_iou(b[None], g).max() >= 0.5
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--engine", default="onnxruntime")
    ap.add_argument("--shots", type=int, default=3)
    ap.add_argument("--threshold", type=float, default=SCORE_THRESHOLD)
    ap.add_argument("--set-config", action="append", default=[], help="a model config override (repeatable)")
    ap.add_argument("--elsewhere-every", type=int, default=1,
                    help="check the other frames for lost true detections after every K-th mark only (they cost a "
                         "detection per frame holding the class)")
    ap.add_argument("--out", type=Path, default=None, help="folder for wrong_removes.{json,md}")
    args = ap.parse_args()
    t_start = time.time()
    supports = load_coco(Path(DEMO_SET) / "supports" / "instances.json")
    queries = load_coco(Path(DEMO_SET) / "queries" / "instances.json")
    det = open_detector(args.checkpoint, engine=args.engine, overrides=args.set_config or None)
    names = list(queries.categories.values())
    for name in names:
        anns = sorted(supports.annotations_of_category(supports.category_id(name)), key=lambda a: a.image_id)
        anns = anns[: args.shots]
        det.add_class(name, [str(supports.image_path(a.image_id)) for a in anns], [a.bbox_xyxy for a in anns])
    snapshot = det.class_entries()
    label_of = {c: names.index(n) for c, n in queries.categories.items()}
    frames = {}
    for image_id in sorted(queries.images):
        gt: dict[int, list] = {}
        for a in queries.annotations_of_image(image_id):
            gt.setdefault(label_of[a.category_id], []).append(a.bbox_xyxy)
        frames[image_id] = (str(queries.image_path(image_id)), {k: np.asarray(v, np.float32) for k, v in gt.items()})
    images = {i: load_image(p) for i, (p, _) in frames.items()}
    before = {i: det.detect(images[i], score_threshold=args.threshold) for i in frames}
    t0 = time.perf_counter()
    for i in frames:
        det.detect(images[i], score_threshold=args.threshold)
    ms_plain = 1000 * (time.perf_counter() - t0) / len(frames)
    marked = []
    for i, d in before.items():
        true = true_mask(d.boxes_xyxy, d.labels, frames[i][1])
        for b, s, lb in zip(d.boxes_xyxy[~true], d.scores[~true], d.labels[~true]):
            marked.append((i, b, float(s), int(lb)))
    rows, ms_neg = [], []
    for k, (i, box, score, label) in enumerate(marked):
        det.replace_classes(snapshot)
        name = names[label]
        try:
            det.add_negatives(name, [frames[i][0]], [box.tolist()])
        except ValueError as e:  # refused as one of the class's own shots
            rows.append({"frame": i, "class": name, "box": box.tolist(), "score": score, "refused": str(e)})
            continue
        t0 = time.perf_counter()
        after = det.detect(images[i], score_threshold=args.threshold)
        ms_neg.append(1000 * (time.perf_counter() - t0))
        mine = after.labels == label
        left = box_iou(after.boxes_xyxy[mine], box[None])[:, 0] if mine.any() else np.zeros(0)
        lost_here = int(true_mask(before[i].boxes_xyxy, before[i].labels, frames[i][1]).sum()
                        - true_mask(after.boxes_xyxy, after.labels, frames[i][1]).sum())
        lost_elsewhere = 0 if k % args.elsewhere_every == 0 else None
        for j in frames if lost_elsewhere is not None else ():
            if j == i:
                continue
            b0 = before[j]
            if label not in frames[j][1] or not (b0.labels == label).any():  # no true box of it to lose
                continue
            a = det.detect(images[j], score_threshold=args.threshold)
            lost_elsewhere += int(true_mask(b0.boxes_xyxy, b0.labels, frames[j][1]).sum()
                                  - true_mask(a.boxes_xyxy, a.labels, frames[j][1]).sum())
        side = float(np.sqrt(max(box[2] - box[0], 0) * max(box[3] - box[1], 0)))
        # a false box on a true object of its class (a part of it, or a loose box around it) against a look-alike
        own = frames[i][1].get(label)
        on_true = bool(own is not None and len(own) and box_iou(box[None], own).max() >= 0.1)
        rows.append({"frame": i, "class": name, "box": [round(float(v), 1) for v in box], "side": round(side, 1),
                     "on_true_object": on_true,
                     "score": round(score, 4), "removed": bool((left < NEGATIVE_IOU).all()),
                     "left_score": round(float(after.scores[mine][left >= NEGATIVE_IOU].max()), 4)
                     if (left >= NEGATIVE_IOU).any() else None,
                     "true_lost_on_frame": lost_here, "true_lost_elsewhere": lost_elsewhere})
        print(f"{k + 1}/{len(marked)} frame {i} {name} side {side:.0f} score {score:.3f} -> "
              f"{'removed' if rows[-1]['removed'] else 'KEPT at ' + str(rows[-1]['left_score'])}", flush=True)
    done = [r for r in rows if "removed" in r]
    summary = {"command": "python benchmarks/wrong_removes.py " + " ".join(
                   f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items() if v not in (None, [], False)),
               "date": time.strftime("%Y-%m-%d"), "seconds": round(time.time() - t_start),
               "model": args.checkpoint or "airdet_lite0 (shipped)", "engine": args.engine, "shots": args.shots,
               "threshold": args.threshold, "marked": len(marked), "refused": len(rows) - len(done),
               "true_detections": int(sum(true_mask(d.boxes_xyxy, d.labels, frames[i][1]).sum()
                                          for i, d in before.items())),
               "removed": sum(r["removed"] for r in done),
               "true_lost_on_frame": sum(r["true_lost_on_frame"] for r in done),
               "true_lost_elsewhere": sum(r["true_lost_elsewhere"] or 0 for r in done),
               "elsewhere_checked": sum(r["true_lost_elsewhere"] is not None for r in done),
               "ms_per_frame": round(ms_plain), "ms_per_frame_one_negative": round(float(np.median(ms_neg)))
               if ms_neg else None,
               "by_size": {label: [sum(r["removed"] for r in done if lo <= r["side"] < hi),
                                   sum(1 for r in done if lo <= r["side"] < hi)] for label, lo, hi in SIZES},
               "by_kind": {kind: {"marked": sum(1 for r in done if r["on_true_object"] == flag),
                                  "removed": sum(r["removed"] for r in done if r["on_true_object"] == flag),
                                  "true_lost_on_frame": sum(r["true_lost_on_frame"] for r in done
                                                            if r["on_true_object"] == flag),
                                  "elsewhere_checked": sum(r["true_lost_elsewhere"] is not None for r in done
                                                           if r["on_true_object"] == flag),
                                  "true_lost_elsewhere": sum(r["true_lost_elsewhere"] or 0 for r in done
                                                             if r["on_true_object"] == flag)}
                           for kind, flag in (("look-alike", False), ("on a true object", True))},
               "rows": rows}
    print(json.dumps({k: v for k, v in summary.items() if k != "rows"}, indent=1))
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "wrong_removes.json").write_text(json.dumps(summary, indent=1))
        lines = [f"# \"Wrong\" on the demo scenes' false boxes ({summary['date']})", "",
                 f"Measured with `{summary['command']}` ({summary['seconds']} s): {summary['model']}, engine "
                 f"{args.engine}, the demo's {len(names)} classes from {args.shots} shots, threshold "
                 f"{args.threshold}; each false box marked alone on a fresh copy of the classes.", "",
                 "| size (sqrt of area) | removed / marked |", "|---|---|"]
        lines += [f"| {k} | {v[0]} / {v[1]} |" for k, v in summary["by_size"].items()]
        lines += ["", "| marked box | removed / marked | true detections lost on its frame | lost on the class's "
                  "other frames (marks checked) |", "|---|---|---|---|"]
        lines += [f"| {k} | {v['removed']} / {v['marked']} | {v['true_lost_on_frame']} | {v['true_lost_elsewhere']} "
                  f"({v['elsewhere_checked']}) |" for k, v in summary["by_kind"].items()]
        lines += ["", "A box \"on a true object\" overlaps a ground-truth box of its class at IoU >= 0.1 (a part of "
                  "it, or a loose box around it): marking it wrong teaches the class that the object's look is "
                  "not it."]
        lines += ["", f"Refused (the class's own shot): {summary['refused']}. Of the scenes' "
                  f"{summary['true_detections']} true detections, lost: "
                  f"{summary['true_lost_on_frame']} on the marked frames, {summary['true_lost_elsewhere']} on the "
                  f"others (checked after {summary['elsewhere_checked']} of the marks). ms per frame: {summary['ms_per_frame']} without negatives, "
                  f"{summary['ms_per_frame_one_negative']} with one (median).", ""]
        (args.out / "wrong_removes.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
