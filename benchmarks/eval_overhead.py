"""Evaluator overhead against the detector's own time, and the classical baselines' speed per image.

    python benchmarks/eval_overhead.py --threads 2 --images 20 --out docs/benchmarks

Builds a throw-away COCO-format fixture of 640x480 scenes (the demo's drawn shapes, 3 classes) in a temporary
folder, holds out 40% of it as the support pool, and runs the full protocol (3 shots, 2 support groups) for the
untrained ``airdet_lite0`` and for template and feature matching. AP figures are not meaningful here (the model is
untrained, the scenes are a fixture); the timings are the point.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from airdet import Detector
from airdet.baselines import FeatureMatcher, TemplateMatcher
from airdet.synth.shapes import make_coco
from airdet.data.dataset import load_coco
from airdet.engine.evaluate import EvalConfig, evaluate


def make_fixture(root: Path, n: int, seed: int = 0) -> Path:
    """n shape scenes of 640x480 (3 classes) under root/images; returns the COCO JSON path."""
    return make_coco(root, n, seed=seed, size=(480, 640))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--images", type=int, default=20)
    parser.add_argument("--out", default="docs/benchmarks")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        ds = load_coco(make_fixture(Path(tmp), args.images), Path(tmp) / "images")
        ids = sorted(ds.images)
        pool_ids = set(ids[: int(0.4 * len(ids))])
        test = ds.subset(set(ids) - pool_ids, name="fixture")
        methods = {"airdet_lite0 (untrained)": lambda: Detector.from_preset("airdet_lite0"),
                   "template": TemplateMatcher, "features": FeatureMatcher}
        for name, make in methods.items():
            method = make()
            t0 = time.perf_counter()
            report = evaluate(method, test, [1, 2, 3], support_source=ds, cfg=EvalConfig(shots=[3], seeds=[0, 1]),
                              progress=False)
            wall = time.perf_counter() - t0
            t = report["timing"]
            rows.append({"method": name, "test_images": len(test.images), "groups": 2, "wall_s": wall,
                         "detect_ms_per_image": t["detect_ms_per_image"],
                         "overhead_ms_per_image": t["overhead_ms_per_image"],
                         "AP50_mean": report["shots"][3]["mean"]["AP50"]})
            print(json.dumps(rows[-1]), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "eval_overhead.json").write_text(json.dumps(rows, indent=2))
    cmd = f"python benchmarks/eval_overhead.py --threads {args.threads} --images {args.images} --out {args.out}"
    lines = ["# Evaluator overhead and baseline speed", "",
             f"Measured with `{cmd}` ({args.threads} threads, {time.strftime('%Y-%m-%d')}): 3-way 3-shot, 2 support "
             f"groups, {len(test.images)} test images of 640x480, per-image times averaged over groups.",
             "Overhead = everything but `detect`: image decoding, support registration, COCOeval.",
             "AP50 is on a drawn-shapes fixture with an untrained model: a smoke value, not a result.", "",
             "| method | detect ms / image | evaluator overhead ms / image | AP50 (fixture) |", "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['method']} | {r['detect_ms_per_image']:.1f} | {r['overhead_ms_per_image']:.1f} | "
                     f"{r['AP50_mean']:.1f} |")
    (out / "eval_overhead.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'eval_overhead.md'}")


if __name__ == "__main__":
    main()
