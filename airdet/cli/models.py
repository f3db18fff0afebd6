"""Model files: ``airdet export-onnx``, ``airdet convert`` (the authors' released weights), ``airdet presets``,
``airdet info``."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from .options import add_model_options, open_model, positive_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export-onnx", help="a model -> ONNX graphs (query image; classes as inputs; supports) for "
                                           "--engine onnxruntime and the torch-free runtime")
    add_model_options(p, device=False)
    p.add_argument("--out", required=True, help="output folder (query.onnx, classes.onnx, supports.onnx, manifest.json)")
    p.add_argument("--int8", metavar="IMAGES",
                   help="quantise the query graph to int8 (QDQ, per-channel weights), calibrated on the images in "
                        "this folder (recursive): frames like the robot's, never a test set")
    p.add_argument("--calibration-images", type=positive_int, default=100,
                   help="with --int8: use at most this many of the folder's images, evenly spaced")
    p.set_defaults(func=export_onnx)
    p = sub.add_parser("convert", help="the authors' released files -> this package's: the AirDet checkpoint "
                                       "(release) or detectron2's MSRA ImageNet backbone (msra)")
    p.add_argument("kind", choices=("release", "msra"))
    p.add_argument("file", help="model_final.pth (release) or R-101.pkl / R-50.pkl (msra)")
    p.add_argument("--out", required=True, help="the .safetensors to write (a JSON is written beside it)")
    p.add_argument("overrides", nargs="*", help="release only: config overrides, e.g. model.head.score_threshold=0.5")
    p.set_defaults(func=convert)
    p = sub.add_parser("presets", help="list the model presets")
    p.set_defaults(func=presets)
    p = sub.add_parser("info", help="parameter counts of a preset or config")
    p.add_argument("preset", help="preset name or YAML path")
    p.add_argument("overrides", nargs="*", help="dotted key=value overrides")
    p.set_defaults(func=info)


def export_onnx(args: argparse.Namespace) -> int:
    from ..runtime import export_onnx as export

    det = open_model(args, engine=False)
    if args.int8:
        from ..runtime.quantize import quantize_engine

        folder = Path(args.int8)
        if not folder.is_dir():
            raise ValueError(f"--int8 {folder}: not a folder of calibration images")
        files = sorted(f for f in folder.rglob("*") if f.suffix.lower() in (".jpg", ".jpeg", ".png", ".bmp"))
        if not files:
            raise ValueError(f"--int8 {folder}: no .jpg / .png / .bmp image in it")
        files = files[:: max(1, len(files) // args.calibration_images)][: args.calibration_images]
        print(f"calibrating the int8 query graph on {len(files)} images of {folder}")
        manifest = quantize_engine(det.model, args.out, files, support_crop=(det.support_size, det.support_context))
    else:
        manifest = export(det.model, args.out, support_crop=(det.support_size, det.support_context))
    for name, rec in manifest["files"].items():
        print(f"wrote {Path(args.out) / name} ({rec['bytes'] / 2**20:.1f} MiB)")
    print(json.dumps({k: manifest[k] for k in ("fingerprint", "opset")}))
    print(f"use it: airdet detect --onnx-dir {args.out} --bank BANK --source SRC (the bank's classes are fed at "
          f"run time; adding one needs no re-export; on a machine without torch: pip install 'airdet[runtime]')")
    return 0


def convert(args: argparse.Namespace) -> int:
    from ..convert.files import convert_msra, convert_release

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


def presets(args: argparse.Namespace) -> int:
    from ..config import preset_names

    print("\n".join(preset_names()))
    return 0


def info(args: argparse.Namespace) -> int:
    import warnings

    from ..build import build_model
    from ..config import load_config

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
