"""Run the results grid of docs/results.md: methods x novel sets x shots x support groups, resumable.

Each cell (method, set, shots, group) registers the group's supports, detects in the first ``--max-images`` test
images of the set, and writes its raw COCO detections to ``RAW/method/set/k{K}_g{G}.json``; a cell whose file
exists is skipped, so an interrupted run continues where it stopped. Supports are drawn exactly as ``airdet eval``
draws them (seed = group index, ``SupportPool.sample`` with ``default_rng([seed, K])``), so every method sees the
same supports. ``benchmarks/results_report.py`` turns the raw files into the tables and plots.

    python benchmarks/results_grid.py --bench /tmp/synth_default --raw /tmp/results_raw --method airdet_lite0 \
        --checkpoint airdet/assets/models/airdet_lite0.safetensors --shots 3 --groups 5 --max-images 40
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from airdet.data.dataset import load_coco
from airdet.data.support import SupportPool
from airdet.evaluation.evaluate import EvalConfig, run_group, sample_support_group
from airdet.images import atomic_write_bytes

SETS = ("indomain_instance", "crossdomain_instance", "indomain_category", "crossdomain_category")


def make_method(name: str, checkpoint: str | None, device: str):
    if name == "template":
        from airdet.baselines import TemplateMatcher

        return TemplateMatcher()
    if name == "features":
        from airdet.baselines import FeatureMatcher

        return FeatureMatcher()
    if not checkpoint:
        raise SystemExit(f"--method {name} needs --checkpoint")
    from airdet import Detector

    return Detector.from_checkpoint(checkpoint, device)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bench", required=True)
    ap.add_argument("--raw", required=True, help="folder for the raw per-cell detections (not committed)")
    ap.add_argument("--method", required=True, help="a label; template | features pick the baselines")
    ap.add_argument("--checkpoint")
    ap.add_argument("--sets", nargs="+", default=list(SETS), choices=SETS)
    ap.add_argument("--shots", type=int, nargs="+", default=[1, 2, 3, 5, 10])
    ap.add_argument("--groups", type=int, default=5)
    ap.add_argument("--max-images", type=int, default=40)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--glr-mean", action="store_true",
                    help="diagnostic: replace the trained GLR shot weighting by a plain mean at inference")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    import cv2

    cv2.setNumThreads(args.threads)
    method = make_method(args.method, args.checkpoint, args.device)
    if args.glr_mean:
        # Not a trained ablation: the rest of the model was trained with GLR's weighted mean of the shots; a plain
        # mean is the same kind of input (a convex combination of the shot features), so the heads still apply.
        from airdet.model.glr import MeanAggregator

        method.model.aggregator = MeanAggregator()
    cfg = EvalConfig(score_threshold=0.05)
    for split in args.sets:
        test = load_coco(Path(args.bench) / split / "test" / "instances.json")
        source = load_coco(Path(args.bench) / split / "supports" / "instances.json")
        test = test.subset(set(sorted(test.images)[: args.max_images]), name=split)
        ids = sorted(test.categories)
        pool = SupportPool(source, ids, exclude_images=set(), min_area=cfg.min_support_area)
        for k in args.shots:
            for g in range(args.groups):
                path = Path(args.raw) / args.method / split / f"k{k}_g{g}.json"
                if path.is_file():
                    continue
                supports = sample_support_group(pool, ids, k, seed=g)
                t0 = time.perf_counter()
                results, t_detect, t_register = run_group(method, test, source, supports, cfg)
                blob = {"method": args.method, "set": split, "shots": k, "group": g,
                        "image_ids": sorted(test.images), "results": results, "detect_s": t_detect,
                        "register_s": t_register, "threads": args.threads,
                        "supports": {c: [[s.image_id, *s.box_xyxy] for s in v] for c, v in supports.items()}}
                atomic_write_bytes(path, json.dumps(blob).encode())
                print(f"{args.method} {split} K={k} g={g}: {len(results)} dets, "
                      f"{1000 * t_detect / len(test.images):.0f} ms/image, {time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
