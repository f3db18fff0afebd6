"""``airdet demo``: the shipped model on the shipped demo set."""
from __future__ import annotations

import argparse
from pathlib import Path

from .options import add_engine_options, add_model_options, add_score_threshold, positive_int

# Not imported from ..pretrained so that `airdet --help` stays free of package imports.
DEMO_SET_DEFAULT = Path(__file__).resolve().parent.parent / "assets" / "demo"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the shipped model on the shipped demo set: register novel classes from 3 shots, "
                                    "detect, print per-class AP50 and time per image (offline)")
    add_model_options(p, preset=False)
    p.add_argument("--demo-dir", default=str(DEMO_SET_DEFAULT), help="folder with supports/ and queries/ (COCO JSON)")
    p.add_argument("--out", default="outputs/demo", help="folder for the annotated images")
    p.add_argument("--shots", type=positive_int, default=3)
    add_score_threshold(p, "draw detections scoring at least this (AP always uses every detection down to 0.05)",
                        old=("--draw-threshold",))
    add_engine_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..demo import run_demo

    run_demo(args.checkpoint, args.demo_dir, args.out, shots=args.shots, device=args.device,
             score_threshold=args.score_threshold, overrides=args.model_overrides or None,
             engine=args.engine or ("onnxruntime" if args.onnx_dir else "torch"),
             onnx_dir=args.onnx_dir, profile=args.profile)
    return 0
