"""``airdet train``, ``airdet finetune`` and ``airdet export``: episodic base training, the fine-tuning comparison
row, and a finished run made into a release file."""
from __future__ import annotations

import argparse
import json

from .options import add_progress, positive_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="episodic base training (one process, or many under torchrun)")
    p.add_argument("config", help="YAML config or preset name")
    p.add_argument("overrides", nargs="*", help="dotted key=value overrides, e.g. train.max_iter=100")
    p.add_argument("--resume", action="store_true", help="continue the run in train.output_dir exactly")
    p.add_argument("--init-weights", metavar="CKPT",
                   help="start from this checkpoint's weights (a .safetensors of the same preset), e.g. the "
                        "end-to-end stage from a heads-only run (configs/synthetic_airdet_lite0_e2e.yaml)")
    p.add_argument("--prepare-only", action="store_true",
                   help="prepare the training data (build or check the feature cache of data.feature_cache, or the "
                        "episodes' records) and stop before the first step; the run's folder is not touched")
    add_progress(p)
    p.set_defaults(func=train)
    p = sub.add_parser("finetune", help="fine-tune a trained model on K shots of novel classes (the comparison row)")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--coco", required=True, help="COCO JSON holding the novel classes' images")
    p.add_argument("--images")
    p.add_argument("--classes", nargs="+", required=True)
    p.add_argument("--shots", type=positive_int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="outputs/finetune")
    p.add_argument("--recipe", help="YAML with a train: mapping, e.g. configs/coco_r101_finetune.yaml")
    p.add_argument("overrides", nargs="*", help="e.g. train.lr=0.001 train.max_iter=3000 (after --recipe)")
    add_progress(p)
    p.set_defaults(func=finetune)
    p = sub.add_parser("export", help="a finished training run -> release file (fp16 safetensors + JSON summary)")
    p.add_argument("run_dir")
    p.add_argument("out", help="e.g. airdet_lite0.safetensors")
    p.add_argument("--recipe", help="config file that trained it (checked against the run's config)")
    p.add_argument("overrides", nargs="*", help="the run's training overrides on top of --recipe, e.g. "
                   "model.scs_init_scale=0")
    p.add_argument("--command", help="the command that reproduces the run, stored in the JSON")
    p.add_argument("--fp32", action="store_true", help="keep fp32 (default: fp16)")
    p.set_defaults(func=export)


def train(args: argparse.Namespace) -> int:
    from ..config import load_config
    from ..training.train import train as run_training

    cfg = load_config(args.config, args.overrides)
    summary = run_training(cfg, resume=args.resume, progress=not args.no_progress, init_weights=args.init_weights,
                           prepare_only=args.prepare_only)
    print(json.dumps(summary, indent=2))
    return 0


def finetune(args: argparse.Namespace) -> int:
    from ..training.finetune import finetune as run_finetune

    summary = run_finetune(args.checkpoint, args.coco, args.classes, args.shots, args.out, images=args.images,
                           seed=args.seed, overrides=args.overrides, progress=not args.no_progress, recipe=args.recipe)
    print(json.dumps(summary, indent=2))
    print(f"fine-tuning took {summary['finetune_minutes']:.2f} minutes (AirDet without fine-tuning: 0)")
    return 0


def export(args: argparse.Namespace) -> int:
    from ..training.export import export_run

    summary = export_run(args.run_dir, args.out, half=not args.fp32, recipe=args.recipe, command=args.command,
                         overrides=args.overrides)
    print(json.dumps(summary, indent=2))
    print(f"wrote {args.out}")
    return 0
