"""Command line: ``airdet demo | presets | info``, a thin layer over the Python API."""
from __future__ import annotations

import argparse
import sys


def _demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    run_demo(args.preset, args.out, shots=args.shots, queries=args.queries, seed=args.seed, device=args.device)
    return 0


def _presets(args: argparse.Namespace) -> int:
    from .config import preset_names

    print("\n".join(preset_names()))
    return 0


def _info(args: argparse.Namespace) -> int:
    import warnings

    from .build import build_model
    from .config import load_config

    cfg = load_config(args.preset, args.overrides)
    cfg.model.backbone.weights = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = build_model(cfg)
    total = sum(p.numel() for p in model.parameters())
    print(f"{cfg.name}: {total / 1e6:.2f}M parameters")
    for name, child in model.named_children():
        n = sum(p.numel() for p in child.parameters())
        print(f"  {name:12s} {n / 1e6:8.2f}M")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="airdet", description="Few-shot object detection without fine-tuning.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="register demo classes from 3 shots and detect them (offline)")
    p.add_argument("--preset", default="airdet_lite0")
    p.add_argument("--out", default="outputs/demo", help="folder for the annotated images")
    p.add_argument("--shots", type=int, default=3)
    p.add_argument("--queries", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.set_defaults(func=_demo)
    p = sub.add_parser("presets", help="list the model presets")
    p.set_defaults(func=_presets)
    p = sub.add_parser("info", help="parameter counts of a preset or config")
    p.add_argument("preset", help="preset name or YAML path")
    p.add_argument("overrides", nargs="*", help="dotted key=value overrides")
    p.set_defaults(func=_info)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, RuntimeError, KeyError) as e:
        print(f"airdet: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
