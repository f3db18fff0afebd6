"""Command line, a thin layer over the Python API:

    airdet demo       the shipped model on the shipped demo set (AP50 per class, ms per image)
    airdet classes    class banks: add classes from a few boxes (or a COCO file), list, remove, show
    airdet detect     detect a bank's classes in images, folders, videos, cameras and ROS bags
    airdet serve      the operator console: a local service and browser page to box classes, watch detections
    airdet eval       N-way K-shot evaluation (COCO metrics, mean +/- std over support groups)
    airdet train      episodic base training (one process, or torchrun)
    airdet finetune   fine-tune on K shots of novel classes (the comparison row)
    airdet export     a finished training run -> release file
    airdet bench      build the synthetic benchmark (build | demo-set)
    airdet presets    list the model presets
    airdet info       parameter counts of a preset or config

Every subcommand imports what it needs when it runs, so ``airdet --help`` and ``--version`` answer at once.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from . import __version__

# Not imported from .pretrained so that `airdet --help` stays free of package imports.
DEMO_SET_DEFAULT = Path(__file__).parent / "assets" / "demo"


def _demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    run_demo(args.checkpoint, args.demo_dir, args.out, shots=args.shots, device=args.device,
             score_threshold=args.score_threshold)
    return 0


def _classes_add(args: argparse.Namespace) -> int:
    from .bank_tools import add_from_coco, load_bank_into, open_detector, parse_box

    if args.from_coco:
        if args.name or args.image or args.box:
            raise ValueError("--from-coco registers every category of the file: give no NAME, --image or --box")
    else:
        if not args.name:
            raise ValueError("give a class NAME with --image F --box X1,Y1,X2,Y2 (repeat for more shots), or "
                             "--from-coco FILE")
        if not args.image or len(args.image) != len(args.box or []):
            raise ValueError(f"give one --box per --image (got {len(args.image or [])} images and "
                             f"{len(args.box or [])} boxes)")
    det = open_detector(args.checkpoint, args.preset, args.device)
    load_bank_into(det, args.bank, create=True)
    if args.from_coco:
        added = add_from_coco(det, args.from_coco, args.images, shots=args.shots, progress=not args.no_progress,
                              replace=args.replace)
        print("added " + ", ".join(f"{n} ({k} shot{'s' if k > 1 else ''})" for n, k in added))
    else:
        det.add_class(args.name, args.image, [parse_box(b) for b in args.box], replace=args.replace)
        print(f"added {args.name!r} ({len(args.image)} shot{'s' if len(args.image) > 1 else ''})")
    det.save_classes(args.bank)
    print(f"{args.bank}: {len(det.classes)} classes for model {det.model_name}")
    return 0


def _classes_list(args: argparse.Namespace) -> int:
    from .class_bank import ClassBank

    meta = ClassBank.read_metadata(args.bank)
    print(f"{args.bank}: {len(meta['names'])} classes, model {meta['model_name'] or '?'} "
          f"(fingerprint {meta['model_fingerprint']})")
    for name, k in zip(meta["names"], meta["shots"]):
        print(f"  {name}  ({k} shot{'s' if k > 1 else ''})")
    return 0


def _classes_remove(args: argparse.Namespace) -> int:
    from .bank_tools import remove_from_bank

    left = remove_from_bank(args.bank, args.name)
    print(f"removed {args.name!r}; {args.bank} has {len(left)} classes: {', '.join(left)}")
    return 0


def _classes_show(args: argparse.Namespace) -> int:
    from .bank_tools import bank_entries, contact_sheet

    meta, entries = bank_entries(args.bank)
    out = args.out or str(Path(args.bank).with_suffix(".png"))
    contact_sheet(entries, out, title=f"{Path(args.bank).name}: {len(entries)} classes, model "
                                      f"{meta['model_name'] or meta['model_fingerprint']}")
    print(f"wrote {out}")
    return 0


def _detect(args: argparse.Namespace) -> int:
    import json

    from .bank_tools import load_bank_into, open_detector
    from .sinks import BagSink, CocoResultsSink, FramesSink, JsonlSink, VideoSink
    from .sources import image_topics, open_source, source_kind
    from .stream import run_stream
    from .structures import check_score_threshold

    check_score_threshold(args.score)
    kind = source_kind(args.source)
    if kind == "bag" and not args.topic:
        topics = image_topics(args.source)
        if not topics:
            raise ValueError(f"{args.source} holds no image topic (sensor_msgs/Image or CompressedImage)")
        print(f"{args.source}: image topics (pick one with --topic):")
        for topic, msgtype, count in topics:
            print(f"  {topic}  {msgtype}  {count} messages")
        return 0
    if args.out_bag and kind != "bag":
        raise ValueError("--out-bag needs a ROS bag --source")
    det = open_detector(args.checkpoint, args.preset, args.device, args.engine, args.onnx_dir)
    load_bank_into(det, args.bank)
    tracker = None
    if args.track:
        from .track import Tracker

        tracker = Tracker(score_threshold=args.score)
    source = open_source(args.source, stride=args.stride, topic=args.topic)
    out = Path(args.out)
    sinks = []
    try:
        sinks.append(JsonlSink(out / "detections.jsonl"))
        sinks.append(CocoResultsSink(out / "results.json", det.classes))
        draw = args.draw
        if draw == "auto":
            draw = "frames" if kind == "images" else "video"
        if draw == "frames":
            sinks.append(FramesSink(out / "frames"))
        elif draw == "video":
            sinks.append(VideoSink(out / "annotated.mp4", fps=getattr(source, "fps", 0.0) or 30.0))
        if args.out_bag:
            sinks.append(BagSink(args.source, args.out_bag, args.det_topic, source.is_ros2, det.classes))
    except BaseException:
        source.close()
        for s in sinks:
            s.close()
        raise
    print(f"detecting {len(det.classes)} classes ({', '.join(det.classes)}) in {args.source} -> {out}", file=sys.stderr)
    summary = run_stream(det, source, sinks, score_threshold=args.score, max_fps=args.max_fps, tracker=tracker,
                         progress=not args.no_progress, max_frames=args.max_frames)
    record = summary.as_dict() | {"source": str(args.source), "bank": str(args.bank), "model": det.model_name,
                                  "classes": det.classes, "score_threshold": args.score}
    (out / "summary.json").write_text(json.dumps(record, indent=2))
    print(summary.text())
    print(f"wrote {out}/detections.jsonl, results.json, summary.json" +
          ("" if draw == "none" else f", {'frames/' if draw == 'frames' else 'annotated.mp4'}") +
          (f"; {args.out_bag} (detections on {args.det_topic})" if args.out_bag else ""))
    if summary.error:
        print(f"airdet: error: {summary.error}", file=sys.stderr)
        return 2
    if summary.frames == 0:
        print("airdet: error: no frame could be read from the source", file=sys.stderr)
        return 2
    return 0


def _serve(args: argparse.Namespace) -> int:
    try:
        import fastapi  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError as e:
        raise ImportError("the console needs FastAPI and uvicorn: pip install 'airdet[serve]'") from e
    from .bank_tools import open_detector
    from .service.server import serve

    det = open_detector(args.checkpoint, args.preset, args.device, args.engine, args.onnx_dir)
    serve(det, args.bank, host=args.host, port=args.port, token_file=args.token_file, source=args.source,
          topic=args.topic, stride=args.stride, max_fps=args.max_fps, score_threshold=args.score)
    return 0


def _export(args: argparse.Namespace) -> int:
    import json

    from .engine.export import export_run

    summary = export_run(args.run_dir, args.out, half=not args.fp32, recipe=args.recipe, command=args.command)
    print(json.dumps(summary, indent=2))
    print(f"wrote {args.out}")
    return 0


def _export_onnx(args: argparse.Namespace) -> int:
    import json

    from .bank_tools import open_detector
    from .runtime import export_onnx

    det = open_detector(args.checkpoint, args.preset, "cpu")
    manifest = export_onnx(det.model, args.out)
    for name, rec in manifest["files"].items():
        print(f"wrote {Path(args.out) / name} ({rec['bytes'] / 2**20:.1f} MiB)")
    print(json.dumps({k: manifest[k] for k in ("fingerprint", "opset")}))
    print(f"use it: airdet detect --engine onnxruntime --onnx-dir {args.out} --bank BANK --source SRC "
          f"(the bank's classes are fed at run time; adding one needs no re-export)")
    return 0


def _convert(args: argparse.Namespace) -> int:
    from .convert.files import convert_msra, convert_release

    if args.kind == "release":
        r = convert_release(args.file, args.out, args.overrides)
        print(f"mapped {r['mapped']} of {r['total']} release keys ({len(r['non_parameters'])} non-parameter keys: "
              f"{', '.join(r['non_parameters']) or 'none'}); unmapped: {', '.join(r['unmapped']) or 'none'}")
        print(f"zero-filled (no release tensor): {', '.join(r['zero_filled']) or 'none'}; left at init: "
              f"{', '.join(r['left_at_init']) or 'none'}; ResNet-{r['depth']}, {r['seconds']:.1f} s")
        print(f"wrote {args.out} (+ its JSON); use it like any checkpoint: airdet eval --checkpoint {args.out} ...")
    else:
        if args.overrides:
            raise ValueError("airdet convert msra takes no config overrides")
        r = convert_msra(args.file, args.out)
        print(f"mapped {r['mapped']} of {r['total']} blobs (ResNet-{r['depth']}, {r['dropped_momentum']} momentum "
              f"blobs dropped), {r['seconds']:.1f} s; wrote {args.out}")
        print("use it with: " + " ".join(f"{k}={v}".replace(" ", "") for k, v in r["config_overrides"].items()))
    return 0


def _bench_demo_set(args: argparse.Namespace) -> int:
    from .bench.demo_set import build_demo_set

    print(build_demo_set(args.bench, args.out, num_classes=args.classes, num_queries=args.queries))
    return 0


def _train(args: argparse.Namespace) -> int:
    import json

    from .config import load_config
    from .engine.train import train

    cfg = load_config(args.config, args.overrides)
    summary = train(cfg, resume=args.resume, progress=not args.no_progress, init_weights=args.init_weights)
    print(json.dumps(summary, indent=2))
    return 0


def _finetune(args: argparse.Namespace) -> int:
    import json

    from .engine.finetune import finetune

    summary = finetune(args.checkpoint, args.coco, args.classes, args.shots, args.out, images=args.images,
                       seed=args.seed, overrides=args.overrides, progress=not args.no_progress, recipe=args.recipe)
    print(json.dumps(summary, indent=2))
    print(f"fine-tuning took {summary['finetune_minutes']:.2f} minutes (AirDet without fine-tuning: 0)")
    return 0


def _bench_build(args: argparse.Namespace) -> int:
    from .bench.build import build

    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise FileExistsError(f"--out {args.out} is a file; give a folder for the benchmark")

    manifest = build(args.preset, args.out, seed=args.seed, progress=not args.no_progress)
    print(f"built {args.preset!r} in {manifest['build_seconds']} s, {manifest['size_mb']} MB -> {args.out} "
          f"({len(manifest['files'])} files; see stats.md and contact_sheet.jpg)")
    return 0


def _bench_validation(args: argparse.Namespace) -> int:
    from .bench.validation import build_validation

    r = build_validation(args.bench, seed=args.seed, group_fraction=args.group_fraction, progress=not args.no_progress)
    print(f"validation split: {len(r['held_out_base'])} base classes of {len(r['held_out_groups'])} groups held out "
          f"({r['base_remaining']} left for training); " + ", ".join(
              f"{s}: {len(c)} classes" for s, c in r["splits"].items()) + f"; {r['build_seconds']} s")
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


def _load_test_set(args: argparse.Namespace):
    from .data.dataset import load_coco
    from .data.lvis import load_lvis
    from .data.splits import coco_split, lvis_split
    from .data.voc import load_voc

    if sum(x is not None for x in (args.coco, args.voc, args.lvis)) != 1:
        raise ValueError("give exactly one of --coco JSON, --voc ROOT, --lvis JSON")
    if args.coco:
        data = load_coco(args.coco, args.images, missing=args.missing)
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


def _eval(args: argparse.Namespace) -> int:
    from .data.dataset import load_coco
    from .engine.evaluate import EvalConfig, evaluate
    from .engine.report import report_markdown, write_report

    test, ids = _load_test_set(args)
    source = load_coco(args.support_coco, args.support_images, missing=args.missing) if args.support_coco else None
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
        from .api import Detector

        if args.onnx_dir and args.engine != "onnxruntime":
            raise ValueError("--onnx-dir goes with --engine onnxruntime")
        method = Detector.from_checkpoint(args.checkpoint, args.device) if args.checkpoint else \
            Detector.from_preset(args.preset, args.device)
        if args.proposals:
            # an inference setting (not a weight): set before the engine, which bakes it into an ONNX export
            method.model.rpn.post_nms_top_n["test"] = args.proposals
        method.set_engine(args.engine, args.onnx_dir)
        if not args.checkpoint:
            print(f"airdet eval: WARNING: preset {args.preset!r} without --checkpoint has untrained heads", file=sys.stderr)
    elif args.method == "template":
        from .baselines import TemplateMatcher

        method = TemplateMatcher()
    else:
        from .baselines import FeatureMatcher

        method = FeatureMatcher()
    cfg = EvalConfig(shots=args.shots, seeds=list(range(args.groups)) if args.seeds is None else args.seeds,
                     score_threshold=args.score_threshold)
    report = evaluate(method, test, ids, support_source=source, cfg=cfg, support_file=args.support_file)
    report["method"] = args.method
    paths = write_report(report, args.out, title=f"{args.method} on {test.name}")
    print(report_markdown(report, f"{args.method} on {test.name}"))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _bounded(convert, ok, want: str):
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


class OneLineParser(argparse.ArgumentParser):
    """argparse, with a usage error as one line (``airdet <command>: error: ...``, exit 2) instead of the usage
    block and the error; ``--help`` still prints the full usage."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def set_threads(n: int) -> None:
    """Use n CPU threads: the environment for OpenMP / MKL pools not yet started, and torch's own setting."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(n)
    import torch

    torch.set_num_threads(n)


def _add_engine_args(p: argparse.ArgumentParser, what: str = "detection") -> None:
    """``--engine`` and ``--onnx-dir``, the same for every command that detects."""
    p.add_argument("--engine", choices=("torch", "torch-compile", "onnxruntime"), default="torch",
                   help=f"what runs {what}: PyTorch, PyTorch with a compiled backbone (the first frame compiles, "
                        "~1.5 min), or ONNX Runtime (CPU; pip install 'airdet[onnx]')")
    p.add_argument("--onnx-dir", help="the --engine onnxruntime graphs (airdet export-onnx); default: exported once "
                                      "into ~/.cache/airdet/onnx/")


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(prog="airdet", description="Few-shot object detection without fine-tuning.")
    parser.add_argument("--version", action="version", version=f"airdet {__version__}")
    parser.add_argument("--threads", type=positive_int, default=None,
                        help="CPU threads for torch and OpenMP (default: torch's choice, one per core). On a machine "
                             "shared with other work, fewer threads than cores is often faster")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    p = sub.add_parser("demo", help="the shipped model on the shipped demo set: register novel classes from 3 shots, "
                                    "detect, print per-class AP50 and time per image (offline)")
    p.add_argument("--checkpoint", help="model file (default: the shipped airdet_lite0)")
    p.add_argument("--demo-dir", default=str(DEMO_SET_DEFAULT), help="folder with supports/ and queries/ (COCO JSON)")
    p.add_argument("--out", default="outputs/demo", help="folder for the annotated images")
    p.add_argument("--shots", type=positive_int, default=3)
    p.add_argument("--score-threshold", "--draw-threshold", dest="score_threshold", type=unit_float, default=0.3,
                   help="draw detections scoring at least this (AP always uses every detection down to 0.05)")
    p.add_argument("--device", default="cpu")
    p.set_defaults(func=_demo)
    p = sub.add_parser("classes", help="class banks: add classes from a few boxes or a COCO file, list, remove, "
                                       "show their support crops")
    cls = p.add_subparsers(dest="classes_command", required=True, metavar="{add,list,remove,show}")
    c = cls.add_parser("add", help="add a class from K (image, box) shots, or every category of a COCO file")
    c.add_argument("name", nargs="?", help="the class name (not with --from-coco)")
    c.add_argument("--image", action="append", help="a support image (repeat for more shots)")
    c.add_argument("--box", action="append", help="its box X1,Y1,X2,Y2 in pixels (one per --image)")
    c.add_argument("--from-coco", help="a COCO JSON: register each category from its first --shots boxes")
    c.add_argument("--images", help="image folder of --from-coco (default: the JSON's folder)")
    c.add_argument("--shots", type=positive_int, default=5, help="boxes per category with --from-coco")
    c.add_argument("--bank", required=True, help="the bank file (created if missing), e.g. site.classes")
    c.add_argument("--checkpoint", help="model file (default: the shipped airdet_lite0)")
    c.add_argument("--preset", help="a preset instead of a checkpoint (untrained heads: for tests)")
    c.add_argument("--replace", action="store_true", help="replace a class of the same name")
    c.add_argument("--device", default="cpu")
    c.add_argument("--no-progress", action="store_true")
    c.set_defaults(func=_classes_add)
    c = cls.add_parser("list", help="the classes of a bank and the model that made it")
    c.add_argument("--bank", required=True)
    c.set_defaults(func=_classes_list)
    c = cls.add_parser("remove", help="remove a class from a bank")
    c.add_argument("name")
    c.add_argument("--bank", required=True)
    c.set_defaults(func=_classes_remove)
    c = cls.add_parser("show", help="a contact sheet PNG of every class's support crops (what the model was given)")
    c.add_argument("--bank", required=True)
    c.add_argument("--out", help="PNG path (default: the bank's path with .png)")
    c.set_defaults(func=_classes_show)
    p = sub.add_parser("detect", help="detect a bank's classes in images, folders, globs, videos, cameras or ROS bags")
    p.add_argument("--bank", required=True, help="class bank (airdet classes add ...)")
    p.add_argument("--source", required=True,
                   help="an image, folder or glob; a video; a camera (0, /dev/video0, rtsp://...); a ROS1 .bag or "
                        "ROS2 bag folder")
    p.add_argument("--checkpoint", help="model file (default: the shipped airdet_lite0; must be the bank's model)")
    p.add_argument("--preset", help="a preset instead of a checkpoint (untrained heads: for tests)")
    p.add_argument("--out", default="outputs/detect", help="output folder (detections.jsonl, results.json, ...)")
    p.add_argument("--score", type=unit_float, default=0.3, help="report detections scoring at least this")
    p.add_argument("--stride", type=positive_int, default=1, help="take every N-th frame of a video or bag")
    p.add_argument("--topic", help="image topic of a bag (without it: list the image topics and exit)")
    p.add_argument("--out-bag", help="write a copy of the input bag with the detections added")
    p.add_argument("--det-topic", default="/airdet/detections", help="the detections topic in --out-bag")
    p.add_argument("--draw", choices=("auto", "frames", "video", "none"), default="auto",
                   help="annotated output: images for image sources, an MP4 for streams (auto), or none")
    p.add_argument("--max-fps", type=positive_float, help="process at most this many frames per second")
    p.add_argument("--max-frames", type=positive_int, help="stop after this many frames")
    p.add_argument("--track", action="store_true",
                   help="link detections across frames (ByteTrack; pip install 'airdet[track]')")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--no-progress", action="store_true")
    _add_engine_args(p)
    p.set_defaults(func=_detect)
    p = sub.add_parser("serve", help="the operator console: a local service and page to box new classes and watch "
                                     "detections")
    p.add_argument("--bank", help="class bank to load at start and save after every change")
    p.add_argument("--checkpoint", help="model file (default: the shipped airdet_lite0)")
    p.add_argument("--preset", help="a preset instead of a checkpoint (untrained heads: for tests)")
    p.add_argument("--host", default="127.0.0.1", help="bind address (beyond loopback every call needs the token)")
    p.add_argument("--port", type=positive_int, default=8000)
    p.add_argument("--token-file", help="bearer token file (created, mode 0600, if missing; default "
                                        "~/.config/airdet/console.token)")
    p.add_argument("--source", help="feed the live stream from any airdet detect source (video, camera, bag, ...)")
    p.add_argument("--topic", help="image topic of a bag --source")
    p.add_argument("--stride", type=positive_int, default=1)
    p.add_argument("--max-fps", type=positive_float, default=10.0, help="rate at which --source frames are posted")
    p.add_argument("--score", type=unit_float, default=0.3, help="initial score threshold")
    p.add_argument("--device", default="cpu")
    _add_engine_args(p)
    p.set_defaults(func=_serve)
    p = sub.add_parser("export-onnx", help="a model -> two ONNX graphs (query image; classes as inputs) for --engine "
                                           "onnxruntime")
    p.add_argument("--checkpoint", help="model file (default: the shipped airdet_lite0)")
    p.add_argument("--preset", help="a preset instead of a checkpoint (untrained heads: for tests)")
    p.add_argument("--out", required=True, help="output folder (query.onnx, classes.onnx, manifest.json)")
    p.set_defaults(func=_export_onnx)
    p = sub.add_parser("export", help="a finished training run -> release file (fp16 safetensors + JSON summary)")
    p.add_argument("run_dir")
    p.add_argument("out", help="e.g. airdet_lite0.safetensors")
    p.add_argument("--recipe", help="config file that trained it (checked against the run's config)")
    p.add_argument("--command", help="the command that reproduces the run, stored in the JSON")
    p.add_argument("--fp32", action="store_true", help="keep fp32 (default: fp16)")
    p.set_defaults(func=_export)
    p = sub.add_parser("eval", help="N-way K-shot evaluation with COCO metrics, mean +/- std over support groups")
    p.add_argument("--method", choices=("model", "template", "features"), default="model")
    p.add_argument("--checkpoint", help="model checkpoint (.safetensors); default: --preset, untrained")
    p.add_argument("--preset", default="airdet_lite0")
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
    p.add_argument("--score-threshold", type=unit_float, default=0.05)
    p.add_argument("--missing", choices=("error", "skip"), default="error", help="images whose file is absent")
    p.add_argument("--max-images", type=positive_int, help="evaluate on the first N test images only")
    p.add_argument("--out", default="outputs/eval")
    p.add_argument("--device", default="cpu")
    _add_engine_args(p, what="--method model")
    p.add_argument("--proposals", type=positive_int,
                   help="proposals kept per class at inference (model.rpn.post_nms_top_n_test; default: the model's)")
    p.set_defaults(func=_eval)
    p = sub.add_parser("train", help="episodic base training (one process, or many under torchrun)")
    p.add_argument("config", help="YAML config or preset name")
    p.add_argument("overrides", nargs="*", help="dotted key=value overrides, e.g. train.max_iter=100")
    p.add_argument("--resume", action="store_true", help="continue the run in train.output_dir exactly")
    p.add_argument("--init-weights", metavar="CKPT",
                   help="start from this checkpoint's weights (a .safetensors of the same preset), e.g. the "
                        "end-to-end stage from a heads-only run (configs/synthetic_airdet_lite0_e2e.yaml)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_train)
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
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_finetune)
    p = sub.add_parser("bench", help="the synthetic few-shot benchmark")
    bench = p.add_subparsers(dest="bench_command", required=True, metavar="{build,demo-set,validation}")
    b = bench.add_parser("build", help="render the benchmark's stored test sets and write its manifest")
    b.add_argument("--preset", default="default", choices=("tiny", "default"))
    b.add_argument("--out", default="data/synth")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--no-progress", action="store_true")
    b.set_defaults(func=_bench_build)
    b = bench.add_parser("demo-set", help="render the shipped demo set from a built default benchmark's splits")
    b.add_argument("--bench", required=True, help="a folder built by: airdet bench build --preset default")
    b.add_argument("--out", default="airdet/assets/demo")
    b.add_argument("--classes", type=positive_int, default=5)
    b.add_argument("--queries", type=positive_int, default=20)
    b.set_defaults(func=_bench_demo_set)
    b = bench.add_parser("validation", help="carve a validation novel split out of a built benchmark's base classes "
                                            "(test sets untouched; training then excludes those classes)")
    b.add_argument("--bench", required=True)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--group-fraction", type=unit_float, default=0.05, help="share of base groups held out")
    b.add_argument("--no-progress", action="store_true")
    b.set_defaults(func=_bench_validation)
    p = sub.add_parser("convert", help="the authors' released files -> this package's: the AirDet checkpoint "
                                       "(release) or detectron2's MSRA ImageNet backbone (msra)")
    p.add_argument("kind", choices=("release", "msra"))
    p.add_argument("file", help="model_final.pth (release) or R-101.pkl / R-50.pkl (msra)")
    p.add_argument("--out", required=True, help="the .safetensors to write (a JSON is written beside it)")
    p.add_argument("overrides", nargs="*", help="release only: config overrides, e.g. model.head.score_threshold=0.5")
    p.set_defaults(func=_convert)
    p = sub.add_parser("presets", help="list the model presets")
    p.set_defaults(func=_presets)
    p = sub.add_parser("info", help="parameter counts of a preset or config")
    p.add_argument("preset", help="preset name or YAML path")
    p.add_argument("overrides", nargs="*", help="dotted key=value overrides")
    p.set_defaults(func=_info)
    try:
        args = parser.parse_args(argv)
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


if __name__ == "__main__":
    sys.exit(main())
