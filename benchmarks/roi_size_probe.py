"""ROI classification by object size: can the head tell a small object's class from its pooled features?

    python benchmarks/roi_size_probe.py --bench ~/.cache/airdet/synth_default_val --images 100 \
        --split indomain_instance crossdomain_instance -- CKPT...

The question it answers (issue 11's "does pooling small ROIs from res4 help them?") without the RPN in the way: each
ground-truth box of the first N test images is pooled as an ROI (the model's own pooling: shared res5 at stride 32,
or per-ROI res4 at stride 16 then res5) and scored by the multi-relation classifier against every class of the split
(K shots each, the first K support boxes of the class by image id). Per COCO size bucket (small < 32^2 px, medium
< 96^2, large) it reports top-1 (the box's own class scores highest of all N), the mean score of the own class and
of the others, and the AUC of own against other scores (the probability that an own-class score beats an
other-class score). A pooling that sees small objects better raises the small bucket's top-1 and AUC.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from proposal_recall import BUCKETS, size_bucket

from airdet import Detector
from airdet.data.dataset import load_coco
from airdet.images import load_image
from airdet.model.transform import to_unit_float


def register_split_classes(det: Detector, supports, shots: int) -> list[str]:
    """Every class of the support pool, its first ``shots`` boxes by image id; returns the names in bank order."""
    for cid in sorted(supports.categories):
        name = supports.categories[cid]
        if name not in det.classes:
            chosen = sorted(supports.annotations_of_category(cid), key=lambda a: (a.image_id, a.id))[:shots]
            det.add_class(name, [load_image(supports.image_path(a.image_id)) for a in chosen],
                          [a.bbox_xyxy for a in chosen])
    return list(det.classes)


@torch.no_grad()
def gt_roi_scores(det: Detector, test, images: int) -> list[tuple[str, int, torch.Tensor]]:
    """Per ground-truth box: (its COCO size bucket, its class's bank index, scores [N] under all N classes)."""
    model = det.model
    names, protos = det._bank.snapshot()
    n = len(names)
    rows = []
    for image_id in sorted(test.images)[:images]:
        anns = [a for a in test.annotations_of_image(image_id) if test.categories[a.category_id] in names]
        if not anns:
            continue
        img = to_unit_float(torch.from_numpy(load_image(test.image_path(image_id))).permute(2, 0, 1))
        batch, _, scales = model.transform([img])
        feats = model.backbone(batch)
        boxes = torch.tensor([a.bbox_xyxy for a in anns], dtype=torch.float32) * scales[0]
        rois = torch.cat([boxes.new_zeros(len(boxes), 1), boxes], dim=1)
        roi_feats, query_terms = model.pool_query_rois(feats["res4"], rois)  # [G, C5, a, a], pooled once per box
        g = len(boxes)
        # every box against every class: G x N pairs, the box's features repeated, the branch = the class
        rep = torch.arange(g).repeat_interleave(n)
        branch = torch.arange(n).repeat(g)
        terms = None if query_terms is None else tuple(t[rep] for t in query_terms)
        logits = model.roi_heads.classifier(roi_feats[rep], protos.roi, branch, terms)
        scores = torch.softmax(logits, dim=1)[:, 1].reshape(g, n)
        for a, s in zip(anns, scores):
            rows.append((size_bucket(a), names.index(test.categories[a.category_id]), s))
    return rows


def auc(pos: torch.Tensor, neg: torch.Tensor) -> float:
    """P(a positive score beats a negative one), ties counted half (the Mann-Whitney statistic)."""
    if not len(pos) or not len(neg):
        return float("nan")
    diff = pos[:, None] - neg[None, :]
    return float(((diff > 0).float() + 0.5 * (diff == 0).float()).mean())


def summarise(rows: list[tuple[str, int, torch.Tensor]]) -> dict[str, dict[str, float]]:
    """Per size bucket: boxes, top-1 %, mean own / other score, AUC own vs other."""
    out = {}
    for name, _, _ in BUCKETS:
        sel = [(c, s) for bucket, c, s in rows if bucket == name]
        if not sel:
            continue
        own = torch.stack([s[c] for c, s in sel])
        mask = torch.ones(len(sel), len(sel[0][1]), dtype=torch.bool)
        for i, (c, _) in enumerate(sel):
            mask[i, c] = False
        other = torch.stack([s for _, s in sel])[mask]
        top1 = sum(int(s.argmax()) == c for c, s in sel) / len(sel)
        out[name] = {"boxes": len(sel), "top1": 100 * top1, "own": float(own.mean()), "other": float(other.mean()),
                     "auc": auc(own, other)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--bench", required=True)
    ap.add_argument("--split", nargs="+", default=["indomain_instance"])
    ap.add_argument("--images", type=int, default=100)
    ap.add_argument("--shots", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    results = {}
    print("| checkpoint | pooling | split | size | boxes | top-1 % | own score | other score | AUC |")
    print("|---|---|---|---|---|---|---|---|---|")
    for path in args.checkpoints:
        for split in args.split:
            test = load_coco(Path(args.bench) / split / "test" / "instances.json")
            supports = load_coco(Path(args.bench) / split / "supports" / "instances.json")
            det = Detector.from_checkpoint(path)
            register_split_classes(det, supports, args.shots)
            res = summarise(gt_roi_scores(det, test, args.images))
            results.setdefault(Path(path).name, {})[split] = res
            for size, r in res.items():
                print(f"| {Path(path).name} | {det.model.roi_pooling} | {split} | {size} | {r['boxes']} | "
                      f"{r['top1']:.1f} | {r['own']:.3f} | {r['other']:.3f} | {r['auc']:.3f} |", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
