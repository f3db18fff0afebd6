"""AP as an operator adds shots to classes that are already registered (``Detector.add_shots``): 1, then 3, 5 and
10 shots, each step appending to the classes of the step before.

Per support group the protocol draws the largest count of shots per class once (``sample_support_group`` at K =
max) and puts them in an order of the group's own (the draw comes sorted by image, and where a class has just that
many candidates every group would draw the same list); a class starts from the first of them and each step appends
the next ones, so the shots at K are the first K of that order, nested as an operator's would be. Each step is scored on the test images like ``airdet eval`` (COCO
AP over every detection down to 0.05).

    python benchmarks/shots_by_appending.py --bench ~/.cache/airdet/synth_default_val --set indomain_instance \\
        --groups 3 --max-images 100 --out docs/benchmarks

Writes shots_by_appending_SET.json and .md into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from airdet.api import open_detector
from airdet.defaults import EVAL_SCORE_THRESHOLD
from airdet.evaluation.coco_metrics import coco_metrics
from airdet.evaluation.evaluate import sample_support_group
from airdet.images import load_image
from common import test_set




def score(det, test, names: dict[str, int], ids: list[int], gt: dict) -> dict:
    """COCO AP / AP50 / APs of ``det`` on the test images, every detection down to 0.05."""
    results = []
    for iid in sorted(test.images):
        d = det.detect(load_image(test.image_path(iid)), EVAL_SCORE_THRESHOLD)
        for (x1, y1, x2, y2), s, n in zip(d.boxes_xyxy.tolist(), d.scores.tolist(), d.names):
            results.append({"image_id": iid, "category_id": names[n], "bbox": [x1, y1, x2 - x1, y2 - y1],
                            "score": float(s)})
    stats, _, _ = coco_metrics(gt, results, ids, sorted(test.images))
    return {k: float(stats[k]) for k in ("AP", "AP50", "APs")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--set", default="indomain_instance")
    ap.add_argument("--checkpoint", default=None, help="default: the shipped airdet_lite0")
    ap.add_argument("--engine", default="onnxruntime")
    ap.add_argument("--shots", type=int, nargs="+", default=[1, 3, 5, 10])
    ap.add_argument("--groups", type=int, default=3)
    ap.add_argument("--max-images", type=int, default=100)
    ap.add_argument("--out", type=Path, default=Path("docs/benchmarks"))
    args = ap.parse_args()
    t_start = time.perf_counter()
    counts = sorted(args.shots)
    test, source, ids, pool, gt = test_set(args.bench / args.set, args.max_images)
    det = open_detector(args.checkpoint, engine=args.engine)
    rows = []
    for g in range(args.groups):
        order = np.random.default_rng([g, counts[-1], 1])
        drawn = {c: [shots[i] for i in order.permutation(len(shots))]
                 for c, shots in sample_support_group(pool, ids, counts[-1], g).items()}
        names = {test.categories[c]: c for c in drawn}
        for name in list(det.classes):
            det.remove_class(name)
        row, have = {"group": g}, 0
        for k in counts:
            t0 = time.perf_counter()
            for c, shots in drawn.items():
                new = shots[have:k]
                images = [load_image(source.image_path(s.image_id)) for s in new]
                boxes = [s.box_xyxy for s in new]
                if have == 0:
                    det.add_class(test.categories[c], images, boxes)
                else:
                    det.add_shots(test.categories[c], images, boxes, max_shots=counts[-1])
            t_add = time.perf_counter() - t0
            have = k
            row[str(k)] = {**score(det, test, names, ids, gt), "add_s": round(t_add, 2)}
            print(json.dumps({"group": g, "shots": k, **row[str(k)]}), flush=True)
        rows.append(row)
    summary = {str(k): {m: [float(np.mean([r[str(k)][m] for r in rows])), float(np.std([r[str(k)][m] for r in rows]))]
                        for m in ("AP", "AP50", "APs")} for k in counts}
    cmd = (f"python benchmarks/shots_by_appending.py --bench {args.bench} --set {args.set} --engine {args.engine} "
           f"--shots {' '.join(map(str, counts))} --groups {args.groups} --max-images {args.max_images}"
           + (f" --checkpoint {args.checkpoint}" if args.checkpoint else ""))
    result = {"date": time.strftime("%Y-%m-%d"), "command": cmd, "model": det.model_name, "set": args.set,
              "groups": rows, "summary": summary, "wall_s": round(time.perf_counter() - t_start, 1)}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"shots_by_appending_{args.set}.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"# Shots added by appending: {args.set}", "",
             f"Measured with `{cmd}` ({result['date']}, {result['wall_s']:.0f} s): {det.model_name}, {len(ids)} "
             f"classes, {len(test.images)} test images; each step appends shots to the classes of the step before "
             "(`add_shots`). Mean ± std over support groups.", "",
             "| shots per class | AP | AP50 | APs |", "|---|---|---|---|"]
    for k in counts:
        s = summary[str(k)]
        lines.append(f"| {k} | " + " | ".join(f"{s[m][0]:.2f} ± {s[m][1]:.2f}" for m in ("AP", "AP50", "APs")) + " |")
    (args.out / f"shots_by_appending_{args.set}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
