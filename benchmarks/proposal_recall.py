"""Proposal recall of trained models: does the support-guided RPN find the objects of the class it is given?

    python benchmarks/proposal_recall.py --bench ~/.cache/airdet/synth_default --images 40 \
        airdet/assets/models/airdet_lite0.safetensors RUN/airdet_heads_s0.safetensors

For each of the first N test images of a split and each class present in it, the RPN runs with that class's
prototype (the first K support images of the class in the split's support pool); recall is the fraction of that
class's boxes that one of the top-P proposals covers at IoU >= 0.5, overall and per COCO size bucket (small under
32^2 px of area, medium under 96^2, large). ``--bn-batch`` runs SCS's BatchNorm layers on each forward's own
statistics instead of the running ones (a diagnostic of the train / test gap of BatchNorm).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch
from torchvision.ops import box_iou

from airdet import Detector
from airdet.data.dataset import load_coco
from airdet.images import load_image
from airdet.model.transform import to_unit_float

BUCKETS = (("small", 0.0, 32.0 ** 2), ("medium", 32.0 ** 2, 96.0 ** 2), ("large", 96.0 ** 2, float("inf")))


def size_bucket(ann) -> str:
    """COCO's size bucket of an annotation: it reads the annotation's area (its box's area when none is given)."""
    area = ann.area or ann.bbox_xywh[2] * ann.bbox_xywh[3]
    return next(name for name, lo, hi in BUCKETS if lo <= area < hi)


def proposal_recall(det: Detector, test, supports, images: int, shots: int, tops: list[int]
                    ) -> dict[int, dict[str, tuple[int, int]]]:
    """For each number of proposals in ``tops``: (boxes covered, boxes) for "all" and each size bucket. The RPN
    runs once per number with its cap set to it (with ``model.rpn.fine_quota_test`` the first k of a larger cap
    are not the k a cap of k keeps)."""
    model = det.model
    cap = dict(model.rpn.post_nms_top_n)
    counts = {top: {name: [0, 0] for name in ("all", *(b[0] for b in BUCKETS))} for top in tops}
    for image_id in sorted(test.images)[:images]:
        anns = test.annotations_of_image(image_id)
        img = to_unit_float(torch.from_numpy(load_image(test.image_path(image_id))).permute(2, 0, 1))
        with torch.no_grad():
            batch, sizes, scales = model.transform([img])
            feats = model.backbone(batch)
        for c in sorted({a.category_id for a in anns}):
            name = test.categories[c]
            if name not in det.classes:
                chosen = sorted(supports.annotations_of_category(supports.category_id(name)),
                                key=lambda a: a.image_id)[:shots]
                det.add_class(name, [load_image(supports.image_path(a.image_id)) for a in chosen],
                              [a.bbox_xyxy for a in chosen])
            dset = det.detection_set()
            proto = dset.prototypes.index([dset.names.index(name)])
            with torch.no_grad():
                fused = model.fusion({lv: feats[lv] for lv in model.fusion.levels}, proto.rpn_kernels)
            mine = [a for a in anns if a.category_id == c]
            for top in tops:
                model.rpn.post_nms_top_n = {**cap, "test": top}
                with torch.no_grad():
                    proposals, _ = model.rpn(fused, sizes)
                iou = box_iou(torch.tensor([a.bbox_xyxy for a in mine]), proposals[0] / scales[0])  # [boxes, P]
                covered = iou.amax(1) >= 0.5 if iou.shape[1] else torch.zeros(len(mine), dtype=torch.bool)
                for a, hit in zip(mine, covered.tolist()):
                    for name in ("all", size_bucket(a)):
                        counts[top][name][0] += int(hit)
                        counts[top][name][1] += 1
    model.rpn.post_nms_top_n = cap
    return {top: {name: (h, t) for name, (h, t) in c.items()} for top, c in counts.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--bench", required=True)
    ap.add_argument("--split", default="indomain_instance")
    ap.add_argument("--images", type=int, default=40)
    ap.add_argument("--shots", type=int, default=3)
    ap.add_argument("--top", type=int, nargs="+", default=[100],
                    help="proposals per class counted (several: one pass, one line each)")
    ap.add_argument("--bn-batch", action="store_true")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="model config overrides, e.g. model.input.min_size_test=720")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    test = load_coco(Path(args.bench) / args.split / "test" / "instances.json")
    supports = load_coco(Path(args.bench) / args.split / "supports" / "instances.json")
    for path in args.checkpoints:
        det = Detector.from_checkpoint(path, overrides=args.set or None)
        if args.bn_batch:
            for m in det.model.fusion.modules():
                if isinstance(m, torch.nn.BatchNorm2d):
                    m.train()
                    m.momentum = 0.0  # batch statistics; the running ones stay as trained
        by_top = proposal_recall(det, test, supports, args.images, args.shots, args.top)
        for top, counts in by_top.items():
            hits, total = counts["all"]
            sizes = ", ".join(f"{name} {h}/{t} = {100 * h / max(t, 1):.1f} %" for name, (h, t) in counts.items()
                              if name != "all")
            print(f"{Path(path).name}: proposal recall@{top} at IoU 0.5 on {args.split} (first {args.images} images,"
                  f" {args.shots} shots{', SCS BN on batch statistics' if args.bn_batch else ''}"
                  f"{''.join(', ' + o for o in args.set)}): {hits}/{total} = "
                  f"{100 * hits / max(total, 1):.1f} % ({sizes})")


if __name__ == "__main__":
    main()
