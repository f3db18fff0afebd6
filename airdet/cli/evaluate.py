"""``airdet eval``: N-way K-shot evaluation with COCO metrics, mean +/- std over support groups."""
from __future__ import annotations

import argparse
import sys

from ..defaults import EVAL_SCORE_THRESHOLD
from .options import add_engine_options, add_model_options, add_score_threshold, open_model, positive_int, unit_float


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="N-way K-shot evaluation with COCO metrics, mean +/- std over support groups")
    p.add_argument("--method", choices=("model", "template", "features"), default="model")
    add_model_options(p)
    p.add_argument("--coco", help="test set: COCO-format JSON")
    p.add_argument("--images", help="image folder of --coco / --lvis (default: the JSON's folder)")
    p.add_argument("--voc", help="test set: PASCAL VOC root (with Annotations/, JPEGImages/, ImageSets/)")
    p.add_argument("--voc-set", default="val")
    p.add_argument("--lvis", help="test set: LVIS JSON")
    p.add_argument("--lvis-split", type=int, choices=(1, 2, 3, 4), help="one of the paper's LVIS splits")
    p.add_argument("--split", choices=("novel", "base"), help="COCO protocol class split (20 VOC classes = novel)")
    p.add_argument("--classes", nargs="+", help="evaluate these class names instead of a split")
    p.add_argument("--support-coco", help="support pool: COCO JSON (default: held-out images of the test set)")
    p.add_argument("--support-images")
    p.add_argument("--support-fraction", type=unit_float, default=0.0,
                   help="without --support-coco: hold out this fraction of test images as the support pool")
    p.add_argument("--support-fraction-seed", type=int, default=0)
    p.add_argument("--support-file", help="fixed support groups (JSON) instead of sampled ones")
    p.add_argument("--shots", type=positive_int, nargs="+", default=[1, 2, 3, 5])
    p.add_argument("--groups", type=positive_int, default=5, help="support groups (seeds 0..G-1) per shot count")
    p.add_argument("--seeds", type=int, nargs="+", help="explicit support-group seeds")
    add_score_threshold(p, "keep detections scoring at least this (AP integrates over every score above it)",
                        default=EVAL_SCORE_THRESHOLD)
    p.add_argument("--missing", choices=("error", "skip"), default="error", help="images whose file is absent")
    p.add_argument("--allow-outside-images", action="store_true",
                   help="read COCO file_names that leave the image folder (absolute or ../ paths; refused by default)")
    p.add_argument("--max-images", type=positive_int, help="evaluate on the first N test images only")
    p.add_argument("--out", default="outputs/eval")
    add_engine_options(p, what="--method model")
    p.add_argument("--proposals", type=positive_int,
                   help="proposals kept per class at inference (the override model.rpn.post_nms_top_n_test=N)")
    p.set_defaults(func=run)


def load_test_set(args: argparse.Namespace):
    """The test set the arguments name and the category ids to evaluate."""
    from ..data.dataset import load_coco
    from ..data.lvis import load_lvis
    from ..data.splits import coco_split, lvis_split
    from ..data.voc import load_voc

    if sum(x is not None for x in (args.coco, args.voc, args.lvis)) != 1:
        raise ValueError("give exactly one of --coco JSON, --voc ROOT, --lvis JSON")
    if args.coco:
        data = load_coco(args.coco, args.images, missing=args.missing, allow_outside=args.allow_outside_images)
        ids = coco_split(data, args.split) if args.split else sorted(data.categories)
    elif args.voc:
        data = load_voc(args.voc, args.voc_set, missing=args.missing)
        ids = sorted(data.categories)
    else:
        data, synonyms = load_lvis(args.lvis, args.images, missing=args.missing)
        ids = lvis_split(synonyms, args.lvis_split) if args.lvis_split else sorted(data.categories)
    if args.classes:
        ids = [data.category_id(n) for n in args.classes]
    return data, ids


def run(args: argparse.Namespace) -> int:
    from ..data.dataset import load_coco
    from ..evaluation.evaluate import EvalConfig, evaluate
    from ..evaluation.report import report_markdown, write_report

    test, ids = load_test_set(args)
    where = args.coco or args.voc or args.lvis
    if not test.images:
        raise ValueError(f"{where}: the test set has no images, so there is nothing to evaluate")
    if not ids:
        raise ValueError(f"{where}: the test set has no categories to evaluate")
    source = load_coco(args.support_coco, args.support_images, missing=args.missing,
                       allow_outside=args.allow_outside_images) if args.support_coco else None
    if source is None and args.support_fraction > 0:
        import numpy as np

        rng = np.random.default_rng(args.support_fraction_seed)
        image_ids = sorted(test.images)
        pool = set(rng.choice(image_ids, size=max(1, int(len(image_ids) * args.support_fraction)), replace=False).tolist())
        source = test
        test = test.subset(set(image_ids) - pool, name=test.name)
    if args.max_images:
        test = test.subset(set(sorted(test.images)[: args.max_images]), name=test.name)
    if args.method == "model":
        # an inference setting, not a weight: a config override, so an ONNX export bakes it in like any other
        overrides = [f"model.rpn.post_nms_top_n_test={args.proposals}"] if args.proposals else None
        method = open_model(args, overrides=overrides)
        if args.preset:
            print(f"airdet eval: WARNING: preset {args.preset!r} without --checkpoint has untrained heads", file=sys.stderr)
    elif args.method == "template":
        from ..baselines import TemplateMatcher

        method = TemplateMatcher()
    else:
        from ..baselines import FeatureMatcher

        method = FeatureMatcher()
    cfg = EvalConfig(shots=args.shots, seeds=list(range(args.groups)) if args.seeds is None else args.seeds,
                     score_threshold=args.score_threshold)
    report = evaluate(method, test, ids, support_source=source, cfg=cfg, support_file=args.support_file)
    report["method"] = args.method
    paths = write_report(report, args.out, title=f"{args.method} on {test.name}")
    print(report_markdown(report, f"{args.method} on {test.name}"))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
