"""How often the shared mode's class ranking keeps the classes that are in the frame: for each test image, with
every class of the set registered (3 shots, support group 0), the share of the classes present in the image (one
box or more) that ``rank_classes`` puts among the top r, for several r; and the ms the ranking costs.

    python benchmarks/class_ranking_recall.py --bench ~/.cache/airdet/synth_default_val --images 100
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from airdet import Detector
from airdet.data.dataset import load_coco
from airdet.data.support import SupportPool
from airdet.images import load_image
from airdet.model.shared_proposals import rank_classes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--sets", nargs="+", default=["indomain_instance", "crossdomain_instance"])
    ap.add_argument("--images", type=int, default=100)
    ap.add_argument("--keep", type=int, nargs="+", default=[1, 3, 5, 8, 10])
    ap.add_argument("--out", type=Path, help="JSON of the result")
    args = ap.parse_args()
    torch.set_num_threads(1)
    det = Detector.from_pretrained()
    m = det.model
    result = {}
    for name in args.sets:
        test = load_coco(args.bench / name / "test" / "instances.json")
        support = load_coco(args.bench / name / "supports" / "instances.json")
        cats = sorted(test.categories)
        pool = SupportPool(support, cats)
        for c in list(det.classes):
            det.remove_class(c)
        rng = np.random.default_rng(0)
        for c in cats:
            shots = pool.sample(c, 3, rng)
            det.add_class(str(c), [support.image_path(s.image_id) for s in shots], [s.box_xyxy for s in shots])
        names, protos = det._bank.snapshot()
        desc = protos.roi.mean(dim=(2, 3))
        kept = {r: 0 for r in args.keep}
        present_total, ms = 0, []
        for image_id in sorted(test.images)[: args.images]:
            present = {str(a.category_id) for a in test.annotations_of_image(image_id) if not a.iscrowd}
            if not present:
                continue
            x = torch.from_numpy(load_image(test.image_path(image_id))).permute(2, 0, 1).float() / 255
            with torch.no_grad():
                feats, _, _ = m.query_features([x])
                res5 = m.query_sources(feats["res4"])[0]
                qi = torch.zeros(len(names), dtype=torch.long)
                t0 = time.perf_counter()
                order = {r: rank_classes(res5, desc, qi, r) for r in args.keep}
                ms.append(1000 * (time.perf_counter() - t0) / len(args.keep))
            present_total += len(present)
            for r, keep in order.items():
                kept[r] += sum(names[i] in present for i in keep.nonzero().squeeze(1).tolist())
        result[name] = {"classes": len(cats), "present_pairs": present_total,
                        "recall": {r: round(100 * kept[r] / max(present_total, 1), 1) for r in args.keep},
                        "rank_ms": round(float(np.median(ms)), 2)}
        print(name, json.dumps(result[name]), flush=True)
    if args.out:
        args.out.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
