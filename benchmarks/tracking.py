"""What `--track` does to false positives: FP per frame against recall, with and without ByteTrack, on synthetic
videos with exact ground truth.

    python benchmarks/tracking.py --threads 2 --out docs/benchmarks

Each video is a slow pan (a 576x432 window moving 64 x 48 px over --length frames) across one of the demo set's
real 640x480 scenes, so every ground-truth box is known in every frame (boxes under half visible are dropped).
The shipped airdet_lite0 detects the demo's 5 novel classes (3 shots) once per frame down to score 0.05; then for
each reporting threshold the raw detections and the tracked ones (a fresh tracker per video, activation at the
threshold, continuation down to 0.1, 2 frames to confirm) are matched to the ground truth (IoU >= 0.5,
same class, greedy by score). The comparison is at equal recall: the raw curve's FP per frame interpolated at the
tracked run's recall.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from airdet import Detector
from airdet.data.dataset import load_coco
from airdet.images import load_image
from airdet.pretrained import pretrained_path
from airdet.structures import Detections
from airdet.track import Tracker

DEMO = Path(__file__).resolve().parents[1] / "airdet" / "assets" / "demo"
WIN = (432, 576)  # window h, w


def pan(image: np.ndarray, boxes: np.ndarray, labels: list[str], length: int):
    """The frames of one pan and their ground truth (boxes in frame pixels, names)."""
    out = []
    for t in range(length):
        dx, dy = round(64 * t / max(length - 1, 1)), round(48 * t / max(length - 1, 1))
        frame = np.ascontiguousarray(image[dy: dy + WIN[0], dx: dx + WIN[1]])
        b = boxes - np.array([dx, dy, dx, dy], np.float32)
        clipped = np.stack([b[:, 0].clip(0, WIN[1]), b[:, 1].clip(0, WIN[0]), b[:, 2].clip(0, WIN[1]),
                            b[:, 3].clip(0, WIN[0])], axis=1) if len(b) else b
        area = lambda x: (x[:, 2] - x[:, 0]).clip(0) * (x[:, 3] - x[:, 1]).clip(0)  # noqa: E731
        keep = area(clipped) >= 0.5 * area(b) if len(b) else np.zeros(0, bool)
        out.append((frame, clipped[keep], [n for n, k in zip(labels, keep) if k]))
    return out


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clip(0).prod(2)
    area = lambda x: (x[:, 2:] - x[:, :2]).prod(1)  # noqa: E731
    return inter / (area(a)[:, None] + area(b)[None] - inter)


def match(dets: Detections, gt_boxes: np.ndarray, gt_names: list[str]) -> tuple[int, int]:
    """(true positives, false positives) of one frame."""
    used = set()
    tp = fp = 0
    names = dets.names
    for i in np.argsort(-dets.scores, kind="stable"):
        cand = [j for j, n in enumerate(gt_names) if n == names[i] and j not in used]
        if cand:
            ious = iou(dets.boxes_xyxy[i: i + 1], gt_boxes[cand])[0]
            if ious.max() >= 0.5:
                used.add(cand[int(ious.argmax())])
                tp += 1
                continue
        fp += 1
    return tp, fp


def keep(d: Detections, t: float) -> Detections:
    m = d.scores >= t
    return Detections(d.boxes_xyxy[m], d.scores[m], d.labels[m], d.class_names)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--videos", type=int, default=10)
    ap.add_argument("--length", type=int, default=10)
    ap.add_argument("--out", default="docs/benchmarks")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    det = Detector.from_checkpoint(pretrained_path("airdet_lite0"))
    queries = load_coco(DEMO / "queries" / "instances.json")
    supports = load_coco(DEMO / "supports" / "instances.json")
    for cid in sorted(supports.categories):
        anns = sorted(supports.annotations_of_category(cid), key=lambda a: a.id)[:3]
        det.add_class(supports.categories[cid], [supports.image_path(a.image_id) for a in anns],
                      [a.bbox_xyxy for a in anns])
    videos = []
    for image_id in sorted(queries.images)[: args.videos]:
        anns = queries.annotations_of_image(image_id)
        boxes = np.asarray([a.bbox_xyxy for a in anns], np.float32).reshape(-1, 4)
        videos.append(pan(load_image(queries.image_path(image_id)), boxes,
                          [queries.categories[a.category_id] for a in anns], args.length))
    raw = [[det.detect(f, score_threshold=0.05) for f, _, _ in v]
           for v in tqdm(videos, desc="detecting", unit="video")]
    n_frames = sum(len(v) for v in videos)
    n_gt = sum(len(g) for v in videos for _, g, _ in v)
    rows = []
    for t in (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5):
        stats = {}
        for mode in ("raw", "tracked"):
            tp = fp = 0
            for v, dets in zip(videos, raw):
                tracker = Tracker(score_threshold=t, min_frames=2) if mode == "tracked" else None
                for (_, gb, gn), d in zip(v, dets):
                    d = keep(d, t) if tracker is None else tracker.update(keep(d, tracker.low_threshold))[0]
                    a, b = match(d, gb, gn)
                    tp += a
                    fp += b
            stats[mode] = (tp / max(n_gt, 1), fp / n_frames)
        rows.append({"threshold": t, "raw_recall": round(stats["raw"][0], 4), "raw_fp_per_frame":
                     round(stats["raw"][1], 3), "tracked_recall": round(stats["tracked"][0], 4),
                     "tracked_fp_per_frame": round(stats["tracked"][1], 3)})
        print(rows[-1], flush=True)
    # raw FP/frame at the tracked recall (recall falls as the threshold rises: interpolate on the sorted curve)
    rr = np.array([r["raw_recall"] for r in rows])
    rf = np.array([r["raw_fp_per_frame"] for r in rows])
    order = np.argsort(rr)
    for r in rows:
        lo, hi = rr.min(), rr.max()
        r["raw_fp_at_tracked_recall"] = (round(float(np.interp(r["tracked_recall"], rr[order], rf[order])), 3)
                                         if lo <= r["tracked_recall"] <= hi else None)
    command = (f"python benchmarks/tracking.py --threads {args.threads} --videos {args.videos} "
               f"--length {args.length}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "tracking.json").write_text(json.dumps({"command": command, "frames": n_frames, "gt_boxes": n_gt,
                                                   "rows": rows}, indent=2))
    lines = ["# `--track`: false positives per frame at equal recall", "", f"`{command}`: {len(videos)} pans of "
             f"{args.length} frames ({n_frames} frames, {n_gt} ground-truth boxes) over the demo set's scenes, "
             "shipped airdet_lite0, 5 classes, 3 shots. Recall and FP per frame at IoU 0.5; the last column is the "
             "untracked curve's FP per frame interpolated at the tracked recall (empty outside its range).", "",
             "| threshold | raw recall | raw FP/frame | tracked recall | tracked FP/frame | raw FP/frame at tracked "
             "recall |", "|---|---|---|---|---|---|"]
    for r in rows:
        at = "" if r["raw_fp_at_tracked_recall"] is None else r["raw_fp_at_tracked_recall"]
        lines.append(f"| {r['threshold']} | {r['raw_recall']} | {r['raw_fp_per_frame']} | {r['tracked_recall']} | "
                     f"{r['tracked_fp_per_frame']} | {at} |")
    (out / "tracking.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
