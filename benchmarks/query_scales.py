"""Which query scales pay: AP, small-object AP and ms per frame of the model's test scale, of a larger one, and of
the two merged (``airdet.query_scales``) under several limits on what the larger scale may contribute.

One engine pass per support group and scale over the test images (detections down to the evaluation threshold
0.05, as ``airdet eval``), then every merge rule applied to the same raw output with the shipped merge code
(``merge_scales``), scored with pycocotools. A rule is (extra sizes, max_box, part suppression):

- ``480``: the model's own scale (``extra_test_sizes: []``);
- ``720 alone``: the larger scale only (what ``min_size_test=720`` gives);
- ``480+720, max_box B``: both merged, the 720 pass keeping only detections under B px (at the 480 scale; 0: all);
- ``+ parts 0.8``: the same with ``model.head.part_suppression: 0.8`` over the merged boxes.

    python benchmarks/query_scales.py --bench ~/.cache/airdet/synth_default_val --set indomain_instance \\
        --groups 5 --max-images 100 --extra 720 --out docs/benchmarks

Writes query_scales_SET.json and .md into ``--out``. Time per frame is the engine's (``--threads``, 20 classes),
beside whatever else runs on the machine: compare rows of one run only.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from airdet.api import open_detector
from airdet.engine.coco_metrics import coco_metrics
from airdet.images import load_image
from airdet.query_scales import drop_parts, merge_scales

_spec = importlib.util.spec_from_file_location("negatives_mission", Path(__file__).with_name("negatives_mission.py"))
_nm = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_nm)

THRESHOLD = 0.05  # airdet eval's
METRICS = ("AP", "AP50", "AP75", "APs", "APm", "APl", "AR100", "ARs")


def rules(extra: int) -> list[tuple[str, tuple[int, ...], float, float, bool]]:
    """(name, extra sizes, max_box, part suppression, the extra scale alone)."""
    out = [("480", (), 0.0, 0.0, False), ("480 + parts 0.8", (), 0.0, 0.8, False),
           (f"{extra} alone", (extra,), 0.0, 0.0, True)]
    for box in (0, 128, 96, 64):
        out.append((f"480+{extra}, max_box {box}", (extra,), float(box), 0.0, False))
    for box in (0, 96):
        out.append((f"480+{extra}, max_box {box} + parts 0.8", (extra,), float(box), 0.8, False))
    return out


def to_results(dets: dict[int, tuple], cats: list[int]) -> list[dict]:
    results = []
    for iid, (boxes, scores, labels) in dets.items():
        for box, score, label in zip(boxes[:100], scores[:100], labels[:100]):
            x1, y1, x2, y2 = (float(v) for v in box)
            results.append({"image_id": iid, "category_id": cats[int(label)], "bbox": [x1, y1, x2 - x1, y2 - y1],
                            "score": float(score)})
    return results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--set", default="indomain_instance")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--engine", default="onnxruntime")
    ap.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                    help="a model config override, e.g. model.proposals=shared for a run's own checkpoint")
    ap.add_argument("--groups", type=int, default=5)
    ap.add_argument("--max-images", type=int, default=100)
    ap.add_argument("--extra", type=int, default=720, help="the larger scale's short side")
    ap.add_argument("--out", type=Path, default=Path("docs/benchmarks"))
    args = ap.parse_args()
    t_start = time.perf_counter()
    test, source, ids, pool, gt = _nm.test_set(args.bench / args.set, args.max_images)
    image_ids = sorted(test.images)
    det = open_detector(args.checkpoint, engine=args.engine, overrides=args.override or None)
    base = det.query_scales
    size = (args.extra, int(round(base.max_size * args.extra / base.min_size)))
    table: dict[str, list[dict]] = {}
    ms: dict[str, list[float]] = {"480": [], str(args.extra): []}
    for g in range(args.groups):
        cats = _nm.register_group(det, test, source, pool, ids, g)
        protos = det._detection_set().prototypes
        raw: dict[int, list] = {}
        for iid in image_ids:
            image = load_image(test.image_path(iid))
            runs = []
            for key, sz in (("480", None), (str(args.extra), size)):
                t0 = time.perf_counter()
                runs.append(det._run_at([image], protos, THRESHOLD, sz)[0])
                ms[key].append(1000 * (time.perf_counter() - t0))
            raw[iid] = (runs, image.shape[:2])
        for name, extra, box, part, alone in rules(args.extra):
            qs = replace(base, extra=extra, max_box=box, part_suppression=part)
            merged = {}
            for iid, (runs, (h, w)) in raw.items():
                if alone:
                    merged[iid] = runs[1]
                elif not extra:
                    b, s, lb = runs[0]
                    keep = drop_parts(b, lb, part) if part and len(b) else np.arange(len(b))
                    merged[iid] = (b[keep], s[keep], lb[keep])
                else:
                    merged[iid] = merge_scales(runs, qs, h, w)
            stats, _, _ = coco_metrics(gt, to_results(merged, cats), ids, image_ids)
            table.setdefault(name, []).append({m: stats[m] for m in METRICS})
        print(json.dumps({"group": g, **{k: v[-1]["AP"] for k, v in table.items()}}), flush=True)
    cmd = (f"python benchmarks/query_scales.py --bench {args.bench} --set {args.set} --groups {args.groups} "
           f"--max-images {args.max_images} --extra {args.extra}"
           + (f" --checkpoint {args.checkpoint}" if args.checkpoint else "") + "".join(f" --override {o}" for o in args.override))
    t480, tx = float(np.median(ms["480"])), float(np.median(ms[str(args.extra)]))
    lines = [f"# Query scales: {args.set}", "",
             f"Measured with `{cmd}` ({time.strftime('%Y-%m-%d')}, {time.perf_counter() - t_start:.0f} s): "
             f"{det.model_name}, engine {args.engine}, {len(ids)} classes, 3 shots, {len(image_ids)} test images, "
             f"{args.groups} support groups (mean ± std over groups). Median ms per frame at {len(ids)} classes: "
             f"480 {t480:.0f}, {args.extra} {tx:.0f}, both {t480 + tx:.0f} (beside other work: compare within "
             "this run).", "",
             "| setting | " + " | ".join(METRICS) + " | ms per frame |", "|---" * (len(METRICS) + 2) + "|"]
    for name, extra, _, _, alone in rules(args.extra):
        rows = table[name]
        cells = []
        for m in METRICS:
            v = np.array([r[m] for r in rows])
            cells.append(f"{v.mean():.2f} ± {v.std():.2f}" if m == "AP" else f"{v.mean():.2f}")
        t = tx if alone else (t480 + tx if extra else t480)
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {t:.0f} |")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"query_scales_{args.set}.md").write_text("\n".join(lines) + "\n")
    (args.out / f"query_scales_{args.set}.json").write_text(json.dumps(
        {"command": cmd, "date": time.strftime("%Y-%m-%d"), "ms_per_frame": {"480": t480, str(args.extra): tx},
         "rules": table}, indent=2) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
