"""What every command's parser shares, declared once: argument types, the one-line usage error, and the option
groups (model, engine, score threshold, output, progress), each flag named as the API argument it sets.

Imports nothing heavy: ``airdet --help`` builds every parser.
"""
from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from typing import Any

from ..defaults import ENGINES, PROFILES, SCORE_THRESHOLD


def _bounded(convert: Callable[[str], Any], ok: Callable[[Any], bool], want: str) -> Callable[[str], Any]:
    """An argparse type: ``convert`` the text, then require ``ok(value)``; the error says ``want``."""
    def parse(text: str):
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"expected {want}, got {v:g}")
        return v
    return parse


positive_int = _bounded(int, lambda v: v >= 1, "a whole number >= 1")
unit_float = _bounded(float, lambda v: 0.0 <= v <= 1.0, "a number in [0, 1]")
positive_float = _bounded(float, lambda v: v > 0, "a number > 0")
# a frame rate: below one frame in 1,000 s a wait overflows time.sleep and means nothing on a robot
frame_rate = _bounded(float, lambda v: 1e-3 <= v <= 1e4, "frames per second in [0.001, 10000]")
port_number = _bounded(int, lambda v: 1 <= v <= 65535, "a port in [1, 65535]")
# more threads than this only exhausts the process's thread limit (100,000 crashed torch's pool)
MAX_THREADS = max(64, 4 * (os.cpu_count() or 1))
thread_count = _bounded(int, lambda v: 1 <= v <= MAX_THREADS, f"a whole number in [1, {MAX_THREADS}]")


class DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Each option's default after its help, unless the help says it already or there is none to say."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "(default" in text or action.default in (None, argparse.SUPPRESS) or action.default == []:
            return text
        return super()._get_help_string(action)


class OneLineParser(argparse.ArgumentParser):
    """argparse, with a usage error as one line (``airdet <command>: error: ...``, exit 2) instead of the usage
    block and the error; ``--help`` still prints the full usage, with each option's default."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", DefaultsFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Deprecated(argparse.Action):
    """An old spelling of an option: stores into the new one's dest and says, once, which name to use."""

    def __init__(self, option_strings: list[str], dest: str, new: str = "", **kwargs: Any) -> None:
        self.new = new
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        print(f"{parser.prog}: {option_string} is deprecated and will be removed in the next release; use "
              f"{self.new}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def add_deprecated(p: argparse.ArgumentParser, old: str, new: str, dest: str, **kwargs: Any) -> None:
    """Accept ``old`` for one more release as a hidden alias of ``new``."""
    p.add_argument(old, dest=dest, action=_Deprecated, new=new, help=argparse.SUPPRESS, **kwargs)


def add_model_options(p: argparse.ArgumentParser, device: bool = True, preset: bool = True) -> None:
    """--checkpoint / --preset (the one model fallback: the shipped airdet_lite0) and --device."""
    p.add_argument("--checkpoint", help="model file (.safetensors); default: the shipped airdet_lite0")
    if preset:
        p.add_argument("--preset", help="a preset instead of a checkpoint (untrained heads: for tests)")
    if device:
        p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--set", dest="model_overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="a model config override, repeatable: inference settings such as model.proposals=shared or "
                        "model.rpn.post_nms_top_n_test=50 (an architecture change is refused by the weights)")


def add_engine_options(p: argparse.ArgumentParser, what: str = "detection") -> None:
    """``--engine`` and ``--onnx-dir``, the same for every command that detects (``Detector``'s arguments)."""
    p.add_argument("--engine", choices=ENGINES, default=None,
                   help=f"what runs {what}: PyTorch, PyTorch with a compiled backbone (the first frame compiles, "
                        "~1.5 min), or ONNX Runtime (CPU; pip install 'airdet[onnx]') (default: torch; onnxruntime "
                        "with --onnx-dir)")
    add_onnx_dir(p)
    p.add_argument("--profile", choices=sorted(PROFILES), default=None,
                   help="query scales: 'fast' one pass at the model's own scale, 'near' a second pass at a 288 px short "
                        "side (objects that fill the frame; the shipped model's own), 'accurate' a second pass at a 720 px "
                        "short side merged with it (2-2.5x the time, more small objects; docs/results.md) "
                        "(default: the model's config)")


def add_onnx_dir(p: argparse.ArgumentParser) -> None:
    p.add_argument("--onnx-dir", help="graphs written by airdet export-onnx. Alone (no --checkpoint / --preset), "
                                      "ONNX Runtime runs them without torch (pip install 'airdet[runtime]'); with "
                                      "--engine onnxruntime and no folder, the model is exported once into "
                                      "~/.cache/airdet/onnx/")


def add_score_threshold(p: argparse.ArgumentParser, help: str, default: float = SCORE_THRESHOLD,
                        old: tuple[str, ...] = ()) -> None:
    """``--score-threshold`` (``Detector.detect``'s ``score_threshold``), with older spellings for one release."""
    p.add_argument("--score-threshold", type=unit_float, default=default, help=help)
    for name in old:
        add_deprecated(p, name, "--score-threshold", "score_threshold", type=unit_float)


def add_progress(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def set_threads(n: int) -> None:
    """Use n CPU threads: the environment for OpenMP / MKL pools not yet started, and torch's own setting."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(n)
    # torch takes its thread count from OMP_NUM_THREADS when it is first imported, and ONNX Runtime's sessions read
    # it too (graph_files.default_threads): only a torch already loaded needs telling, and a command that never
    # needs torch (--onnx-dir) never pays for importing it
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)


def open_model(args: argparse.Namespace, overrides: list[str] | None = None, engine: bool = True) -> Any:
    """The detector the model options name: ``--onnx-dir`` alone is the torch-free ``OnnxDetector`` over those
    graphs; anything else ``airdet.api.open_detector`` (``engine=False``: the torch engine)."""
    onnx_dir = getattr(args, "onnx_dir", None)
    name = getattr(args, "engine", None)
    # a profile is config overrides, applied before --set's (which win): one path for both, in every engine
    profile = list(PROFILES[args.profile]) if getattr(args, "profile", None) else []
    wanted = [*profile, *args.model_overrides, *(overrides or [])]
    if onnx_dir and not args.checkpoint and not getattr(args, "preset", None) and name in (None, "onnxruntime"):
        if getattr(args, "device", "cpu") != "cpu":
            raise ValueError("--onnx-dir runs on the CPU (ONNX Runtime); drop --device")
        from ..runtime.onnx_detector import OnnxDetector

        det = OnnxDetector(onnx_dir)
        if wanted:  # the run-time keys (query scales); the rest are baked into the graphs: refused, named
            det.apply_overrides(wanted)
        return det
    try:
        from ..api import open_detector
    except ImportError as e:
        if getattr(e, "name", None) in ("torch", "torchvision"):
            raise ImportError("this command needs torch (pip install 'airdet[torch]'); without torch, run exported "
                              "graphs: --onnx-dir DIR (airdet export-onnx on a machine with torch)") from e
        raise
    name = name or ("onnxruntime" if onnx_dir else "torch")
    return open_detector(args.checkpoint, getattr(args, "preset", None), getattr(args, "device", "cpu"),
                         name if engine else "torch", onnx_dir if engine else None, overrides=wanted or None)
