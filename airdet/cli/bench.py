"""``airdet bench``: the synthetic few-shot benchmark (build, the demo set, the validation split)."""
from __future__ import annotations

import argparse
from pathlib import Path

from .options import add_progress, positive_int, unit_float


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="the synthetic few-shot benchmark")
    bench = p.add_subparsers(dest="bench_command", required=True, metavar="{build,demo-set,validation}")
    b = bench.add_parser("build", help="render the benchmark's stored test sets and write its manifest")
    b.add_argument("--preset", default="default", choices=("tiny", "default"))
    b.add_argument("--out", default="data/synth")
    b.add_argument("--seed", type=int, default=0)
    add_progress(b)
    b.set_defaults(func=build)
    b = bench.add_parser("demo-set", help="render the shipped demo set from a built default benchmark's splits")
    b.add_argument("--bench", required=True, help="a folder built by: airdet bench build --preset default")
    b.add_argument("--out", default="airdet/assets/demo")
    b.add_argument("--classes", type=positive_int, default=5)
    b.add_argument("--queries", type=positive_int, default=20)
    b.set_defaults(func=demo_set)
    b = bench.add_parser("validation", help="carve a validation novel split out of a built benchmark's base classes "
                                            "(test sets untouched; training then excludes those classes)")
    b.add_argument("--bench", required=True)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--group-fraction", type=unit_float, default=0.05, help="share of base groups held out")
    add_progress(b)
    b.set_defaults(func=validation)


def build(args: argparse.Namespace) -> int:
    from ..synth.build import build as build_bench

    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise FileExistsError(f"--out {args.out} is a file; give a folder for the benchmark")
    manifest = build_bench(args.preset, args.out, seed=args.seed, progress=not args.no_progress)
    print(f"built {args.preset!r} in {manifest['build_seconds']} s, {manifest['size_mb']} MB -> {args.out} "
          f"({len(manifest['files'])} files; see stats.md and contact_sheet.jpg)")
    return 0


def demo_set(args: argparse.Namespace) -> int:
    from ..synth.demo_set import build_demo_set

    print(build_demo_set(args.bench, args.out, num_classes=args.classes, num_queries=args.queries))
    return 0


def validation(args: argparse.Namespace) -> int:
    from ..synth.validation import build_validation

    r = build_validation(args.bench, seed=args.seed, group_fraction=args.group_fraction, progress=not args.no_progress)
    print(f"validation split: {len(r['held_out_base'])} base classes of {len(r['held_out_groups'])} groups held out "
          f"({r['base_remaining']} left for training); " + ", ".join(
              f"{s}: {len(c)} classes" for s, c in r["splits"].items()) + f"; {r['build_seconds']} s")
    return 0
