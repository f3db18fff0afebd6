"""Anchor coverage: the fraction of training and test boxes that some RPN anchor reaches at IoU >= 0.5 (and 0.3).

    python benchmarks/anchor_coverage.py --bench /tmp/synth_default --train-scenes 300 --out docs/benchmarks

Boxes are taken in the model's input pixels (after the test-time resize of the preset, min_size_test / max_size),
as the RPN sees them; training boxes come from freshly rendered base-class query scenes (the trainer's renderer,
without the supports), test boxes from the four stored test sets. Each anchor set (sizes, offset) is scored by the
best IoU any anchor reaches with each box. The first candidates are single-level (AirDet's RPN runs on the
stride-16 res4 map only); the last ones add anchor levels on denser grids (stride 8 and 4, as an FPN-style RPN on
res3 / res2 would), to show what a coverage of 99 % at IoU 0.5 would take: a box of side s can be missed by
up to stride / 2 in each axis, and IoU 0.5 allows an offset of only about s / 6 per axis at equal size.
Writes anchor_coverage.md and .json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.ops import box_iou

from airdet.synth.build import SPLITS
from airdet.synth.synthetic import SyntheticEpisodes
from airdet.config import load_config
from airdet.data.dataset import load_coco
from airdet.model.rpn import anchor_grid

R3 = (0.5, 1.0, 2.0)
R5 = (1 / 3, 0.5, 1.0, 2.0, 3.0)
S2 = (16, 23, 32, 45, 64, 91, 128, 181, 256, 362)  # sqrt(2) steps
# name -> anchor levels, each (sizes, aspect ratios, centre offset in pixels, stride)
CANDIDATES = {
    "current (32-512, offset 0)": [((32, 64, 128, 256, 512), R3, 0.0, 16)],
    "16-256, offset 0": [((16, 32, 64, 128, 256), R3, 0.0, 16)],
    "16-256, offset 8": [((16, 32, 64, 128, 256), R3, 8.0, 16)],
    "16-362 (x sqrt2), offset 8": [(S2, R3, 8.0, 16)],
    "+ stride 8 (8-23 px), stride 16 (32-362)": [((8, 11, 16, 23), R3, 4.0, 8), (S2[2:], R3, 8.0, 16)],
    # the fine level as configured (model.rpn.fine_anchor_sizes) beside the shipped stride-16 anchors
    "shipped + stride 8 (8-23 px), offset 0": [((8, 11, 16, 23), R3, 0.0, 8), ((32, 64, 128, 256, 512), R3, 0.0, 16)],
    "+ stride 4 (6-11 px), stride 8 (16-23), stride 16 (32-362)": [
        ((6, 8, 11), R3, 2.0, 4), ((16, 23), R3, 4.0, 8), (S2[2:], R3, 8.0, 16)],
    "the same, ratios 1/3-3 (5)": [
        ((6, 8, 11), R5, 2.0, 4), ((16, 23), R5, 4.0, 8), (S2[2:], R5, 8.0, 16)],
}


def best_iou(boxes: torch.Tensor, h: int, w: int, levels) -> torch.Tensor:
    best = torch.zeros(len(boxes))
    for sizes, ratios, offset, stride in levels:
        base = AnchorGenerator().generate_anchors(list(sizes), list(ratios))
        anchors = anchor_grid(base, stride, (h + stride - 1) // stride, (w + stride - 1) // stride, offset)
        best = torch.maximum(best, box_iou(boxes, anchors).amax(dim=1))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", required=True, help="a built default benchmark")
    ap.add_argument("--preset", default="airdet_lite0")
    ap.add_argument("--train-scenes", type=int, default=300)
    ap.add_argument("--min-size", type=int, default=0,
                    help="the test-time short side (model.input.min_size_test; 0: the preset's)")
    ap.add_argument("--out", default="docs/benchmarks")
    args = ap.parse_args()
    t0 = time.perf_counter()
    cfg = load_config(args.preset).model.input
    if args.min_size:
        cfg.min_size_test = args.min_size
        cfg.max_size = max(cfg.max_size, round(args.min_size * 800 / 480))
    sets: dict[str, list[tuple[np.ndarray, int, int]]] = {}
    for split in SPLITS:
        ds = load_coco(Path(args.bench) / split / "test" / "instances.json")
        sets[f"test: {split}"] = [(np.array([a.bbox_xyxy]), ds.images[a.image_id].height, ds.images[a.image_id].width)
                                  for a in ds.annotations]
    episodes = SyntheticEpisodes(args.bench, shots=1, ways=2)
    train = []
    for draw in range(args.train_scenes):
        scene, boxes, _, _ = episodes.query_scene(draw, np.random.default_rng([0, draw]))
        train += [(np.array([b]), scene.shape[0], scene.shape[1]) for b in boxes]
    sets["train: base-class scenes"] = train
    rows = []
    for set_name, items in sets.items():
        scaled = []
        for box, h, w in items:  # the test-time resize of the preset
            s = min(cfg.min_size_test / min(h, w), cfg.max_size / max(h, w))
            scaled.append((torch.tensor(box * s, dtype=torch.float32), round(h * s), round(w * s)))
        sides = np.array([float(np.sqrt((b[0, 2] - b[0, 0]) * (b[0, 3] - b[0, 1]))) for b, _, _ in scaled])
        row = {"set": set_name, "boxes": len(scaled), "side_p5": float(np.percentile(sides, 5)),
               "side_median": float(np.median(sides)), "side_p95": float(np.percentile(sides, 95)),
               "under_32px": float((sides < 32).mean())}
        for name, levels in CANDIDATES.items():
            ious = torch.cat([best_iou(b, h, w, levels) for b, h, w in scaled])
            row[name] = {"iou50": float((ious >= 0.5).float().mean()), "iou30": float((ious >= 0.3).float().mean())}
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = "anchor_coverage" + (f"_{args.min_size}" if args.min_size else "")
    (out / f"{stem}.json").write_text(json.dumps(rows, indent=2))
    cmd = (f"python benchmarks/anchor_coverage.py --bench {args.bench} --train-scenes {args.train_scenes} "
           + (f"--min-size {args.min_size} " if args.min_size else "") + f"--out {args.out}")
    lines = ["# Anchor coverage", "", f"Measured with `{cmd}` ({time.strftime('%Y-%m-%d')}, "
             f"{time.perf_counter() - t0:.0f} s): boxes in `{args.preset}`'s input pixels (test-time resize to a "
             f"short side of {cfg.min_size_test}), "
             "fraction reached by some anchor at IoU >= 0.5 (IoU >= 0.3 in brackets). Single-level candidates "
             "are on AirDet's stride-16 map; the last columns add denser anchor levels.", "",
             "| boxes | n | side p5 / median / p95 (px) | < 32 px | " + " | ".join(CANDIDATES) + " |",
             "|---|---|---|---|" + "---|" * len(CANDIDATES)]
    for r in rows:
        cells = " | ".join(f"{100 * r[n]['iou50']:.1f} % ({100 * r[n]['iou30']:.1f} %)" for n in CANDIDATES)
        lines.append(f"| {r['set']} | {r['boxes']} | {r['side_p5']:.0f} / {r['side_median']:.0f} / "
                     f"{r['side_p95']:.0f} | {100 * r['under_32px']:.1f} % | {cells} |")
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / stem}.md")


if __name__ == "__main__":
    main()
