"""Command line, a thin layer over the Python API; one module per command group, each parser beside its handler:

    airdet demo         the shipped model on the shipped demo set (AP50 per class, ms per image)     demo.py
    airdet classes      class banks: add from a few boxes (or a COCO file), list, remove, show        classes.py
    airdet detect       a bank's classes in images, folders, videos, cameras and ROS bags            detect.py
    airdet serve        the operator console: box classes in a browser, watch detections              serve.py
    airdet eval         N-way K-shot evaluation (COCO metrics, mean +/- std over support groups)     evaluate.py
    airdet train        episodic base training (one process, or torchrun)                            train.py
    airdet finetune     fine-tune on K shots of novel classes (the comparison row)                   train.py
    airdet export       a finished training run -> release file                                      train.py
    airdet export-onnx  a model -> ONNX graphs for --engine onnxruntime                              models.py
    airdet convert      the authors' released weights -> this package's                              models.py
    airdet presets      list the model presets                                                       models.py
    airdet info         parameter counts of a preset or config                                       models.py
    airdet bench        the synthetic benchmark (build | demo-set | validation | photo-base)        bench.py

Every handler imports what it needs when it runs, so ``airdet --help`` and ``--version`` answer at once.
"""
from __future__ import annotations

import argparse
import re
import sys

from ..version import __version__
from . import bench, classes, demo, detect, evaluate, models, serve, train
from .options import OneLineParser, set_threads, thread_count

COMMAND_GROUPS = (demo, classes, detect, serve, evaluate, train, models, bench)


def build_parser() -> OneLineParser:
    """The ``airdet`` parser with every command."""
    parser = OneLineParser(prog="airdet", description="Few-shot object detection without fine-tuning.")
    parser.add_argument("--version", action="version", version=f"airdet {__version__}")
    parser.add_argument("--threads", type=thread_count, default=None,
                        help="CPU threads for torch and OpenMP (default: torch's choice, one per core). On a machine "
                             "shared with other work, fewer threads than cores is often faster")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    for group in COMMAND_GROUPS:
        group.register(sub)
    return parser


def hoist_threads(argv: list[str]) -> list[str]:
    """``--threads N`` wherever it stands (``airdet detect ... --threads 1`` too), moved before the command, where
    the parser reads it."""
    front, rest, i = [], [], 0
    while i < len(argv):
        if argv[i] == "--threads" and i + 1 < len(argv):
            front += argv[i: i + 2]
            i += 2
            continue
        (front if argv[i].startswith("--threads=") else rest).append(argv[i])
        i += 1
    return front + rest


def join_negative_values(argv: list[str]) -> list[str]:
    """``--box -5,0,10,10`` as ``--box=-5,0,10,10``: argparse reads a value that starts with '-' and is not a plain
    number as an option (the box is then refused for its numbers, with a message that says why)."""
    out: list[str] = []
    for arg in argv:
        if out and out[-1] == "--box" and arg.startswith("-") and "," in arg:
            out[-1] = f"--box={arg}"
        else:
            out.append(arg)
    return out


OVERRIDE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)+=")


def parse(parser: OneLineParser, argv: list[str]) -> argparse.Namespace:
    """``parser.parse_args``, but dotted ``key=value`` overrides that come after an option (``airdet train CFG
    --resume train.max_iter=100``) join the command's overrides: argparse takes no positional after an option, and
    said only "unrecognized arguments"."""
    args, extra = parser.parse_known_args(argv)
    if extra:
        if isinstance(getattr(args, "overrides", None), list) and all(OVERRIDE.match(x) for x in extra):
            args.overrides = [*args.overrides, *extra]
        else:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parse(parser, join_negative_values(hoist_threads(sys.argv[1:] if argv is None else list(argv))))
    except SystemExit as e:  # --help, --version (0) or a usage error (2, one line on stderr): a code, not a raise
        return int(e.code or 0)
    if args.threads is not None:
        set_threads(args.threads)
    try:
        return args.func(args)
    except (ValueError, OSError, RuntimeError, KeyError, ImportError) as e:
        print(f"airdet: error: {e.args[0] if isinstance(e, KeyError) and e.args else e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("airdet: interrupted", file=sys.stderr)
        return 130
