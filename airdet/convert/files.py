"""Reading the released files without running code from them, and writing this package's files from them.

    airdet convert release model_final.pth --out airdet_r101_release.safetensors
    airdet convert msra R-101.pkl --out r101_msra.safetensors
"""
from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ..build import build_model
from ..checkpoint import save_checkpoint
from ..config import load_config
from ..images import atomic_write_bytes, file_sha256
from . import release as rel
from .safe_pickle import load_array_pickle

RELEASE_PRESET = "airdet_r101_release"
# detectron2's defaults for the MSRA backbones, on 0-255 BGR pixels
D2_PIXEL_MEAN = (103.530, 116.280, 123.675)
D2_PIXEL_STD = (1.0, 1.0, 1.0)
FROZEN_BN_EPS = 1e-5  # torchvision's FrozenBatchNorm2d (and detectron2's)


class ConversionError(ValueError):
    """A file that is not what the converter expects (its first mismatches are named)."""


def _tensors(obj: dict, what: str) -> dict[str, Tensor]:
    out = {}
    for k, v in obj.items():
        if isinstance(v, np.ndarray):
            v = torch.from_numpy(np.ascontiguousarray(v))
        if not isinstance(v, Tensor):
            raise ConversionError(f"{what}: entry {k!r} is a {type(v).__name__}, not a tensor or array")
        out[str(k)] = v
    return out


def read_release_state(path: str | Path) -> dict[str, Tensor]:
    """The model state dict in a detectron2 checkpoint (``torch.save``'d ``{"model": ..., ...}``, read with
    ``weights_only=True``) or a detectron2-zoo ``.pkl`` (``{"model": {name: array}}``, read with the array-only
    unpickler)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    if path.suffix == ".pkl":
        data = load_array_pickle(path)
    else:
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # torch names the global it refused
            raise ConversionError(f"{path}: not loadable as plain weights ({type(e).__name__}: "
                                  f"{str(e).splitlines()[0][:300]})") from None
    if isinstance(data, dict) and isinstance(data.get("model"), dict):
        data = data["model"]
    if not isinstance(data, dict):
        raise ConversionError(f"{path}: expected a state dict (or a dict with a 'model' state dict), got "
                              f"{type(data).__name__}")
    return _tensors(data, str(path))


def _release_depth(state: dict[str, Tensor], what: str) -> int:
    if "backbone.res4.22.conv1.weight" in state:
        return 101
    if "backbone.res4.5.conv1.weight" in state and "backbone.res4.6.conv1.weight" not in state:
        return 50
    first = ", ".join(sorted(state)[:5])
    raise ConversionError(f"{what} is not a released AirDet checkpoint: no detectron2 ResNet-50/101 res4 keys "
                          f"(backbone.res4.N.conv1.weight); its first keys are: {first}")


def convert_release(path: str | Path, out: str | Path, overrides: list[str] | None = None) -> dict:
    """Convert the release's ``model_final.pth`` into a checkpoint of the ``airdet_r101_release`` preset.

    Returns the report (also stored in the checkpoint's JSON): mapped / total keys, unmapped keys, parameters
    zero-filled or left at init, seconds.

    Raises:
        ConversionError: the file's keys or shapes are not the release's (the first mismatches are named), or it
            holds anything but tensors.
    """
    t0 = time.perf_counter()
    path = Path(path)
    state = read_release_state(path)
    depth = _release_depth(state, str(path))
    extra = [] if depth == 101 else ["model.backbone.name=resnet50_c4"]
    if "pixel_mean" in state:  # the file's own statistics (0-255 BGR) win over the preset's
        mean = state["pixel_mean"].flatten().tolist()
        std = state["pixel_std"].flatten().tolist() if "pixel_std" in state else list(D2_PIXEL_STD)
        extra += [f"model.backbone.pixel_mean=[{','.join(repr(v / 255) for v in mean)}]",
                  f"model.backbone.pixel_std=[{','.join(repr(v / 255) for v in std)}]"]
    cfg = load_config(RELEASE_PRESET, extra + (overrides or []))
    with warnings.catch_warnings(), torch.device("meta"):  # shapes only, no memory: a refusal comes at once
        warnings.simplefilter("ignore", UserWarning)
        shapes = build_model(cfg.model, seed=0)
    template = shapes.state_dict()
    r = cfg.model.rpn
    c2 = shapes.backbone.channels["res2"]
    links = rel.release_links(depth, c2, cfg.model.scs_fused_channels or 2 * c2, len(r.anchor_sizes),
                              len(r.aspect_ratios))
    expected = {k: tuple(v.shape) for k, v in rel.to_release(template, links).items()}
    try:
        rel.check_layout(state, expected, str(path))
        ours, report = rel.from_release(state, links, template)
    except ValueError as e:
        raise ConversionError(str(e)) from None
    if report["left_at_init"]:
        raise ConversionError(f"{path}: {len(report['left_at_init'])} parameters would stay at init, e.g. "
                              f"{report['left_at_init'][:5]}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "randomly initialised": every weight is loaded below
        model = build_model(cfg.model, seed=0)
    model.load_state_dict(ours, strict=True)
    report.update(depth=depth, seconds=round(time.perf_counter() - t0, 2), source=path.name,
                  source_sha256=file_sha256(path))
    save_checkpoint(out, model, cfg, extra={"converted_from_release": report})
    return report


# ------------------------------------------------------------------------------------------------------------ MSRA
def msra_names(depth: int) -> dict[str, str]:
    """Caffe2 / Detectron blob names of the MSRA ImageNet ResNet -> torchvision ResNet parameter names (BN blobs
    are affine scale ``_s`` and bias ``_b`` only)."""
    names = {"conv1_w": "conv1.weight", "res_conv1_bn_s": "bn1.weight", "res_conv1_bn_b": "bn1.bias",
             "fc1000_w": "fc.weight", "fc1000_b": "fc.bias"}
    for stage, blocks in zip(range(2, 6), rel.BLOCKS[depth]):
        for b in range(blocks):
            c2, tv = f"res{stage}_{b}", f"layer{stage - 1}.{b}"
            for branch, i in (("2a", 1), ("2b", 2), ("2c", 3)):
                names[f"{c2}_branch{branch}_w"] = f"{tv}.conv{i}.weight"
                names[f"{c2}_branch{branch}_bn_s"] = f"{tv}.bn{i}.weight"
                names[f"{c2}_branch{branch}_bn_b"] = f"{tv}.bn{i}.bias"
            if b == 0:
                names[f"{c2}_branch1_w"] = f"{tv}.downsample.0.weight"
                names[f"{c2}_branch1_bn_s"] = f"{tv}.downsample.1.weight"
                names[f"{c2}_branch1_bn_b"] = f"{tv}.downsample.1.bias"
    return names


def convert_msra(path: str | Path, out: str | Path) -> dict:
    """Convert detectron2's MSRA ImageNet ``R-50.pkl`` / ``R-101.pkl`` into a torchvision-named state dict for
    ``model.backbone.weights``, plus a JSON of the config switches that make its features the release's.

    Raises:
        ConversionError: unknown or missing blobs, wrong shapes (first ones named).
        UnsafePickleError: the pickle names anything but numpy arrays and containers.
    """
    from torchvision.models import resnet50, resnet101

    t0 = time.perf_counter()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    data = load_array_pickle(path)
    if isinstance(data, dict) and isinstance(data.get("blobs"), dict):
        data = data["blobs"]
    if not isinstance(data, dict):
        raise ConversionError(f"{path}: expected a dict of arrays, got {type(data).__name__}")
    blobs = {k: v for k, v in data.items() if not str(k).endswith("_momentum")}
    depth = 101 if "res4_22_branch2a_w" in blobs else 50 if "res4_5_branch2a_w" in blobs else None
    if depth is None:
        raise ConversionError(f"{path}: not an MSRA ResNet-50/101 .pkl (no res4_N_branch2a_w blobs); first keys: "
                              f"{', '.join(sorted(map(str, blobs))[:5])}")
    names = msra_names(depth)
    with torch.device("meta"):
        shapes = {k: tuple(v.shape) for k, v in (resnet101 if depth == 101 else resnet50)().state_dict().items()}
    missing = [k for k in names if k not in blobs and not k.startswith("fc1000")]
    extra = [k for k in blobs if k not in names]
    wrong = [f"{k} {tuple(np.shape(blobs[k]))} (expected {shapes[names[k]]})" for k in names
             if k in blobs and tuple(np.shape(blobs[k])) != shapes[names[k]]]
    if missing or extra or wrong:
        parts = [f"{len(x)} {what}, first: {', '.join(x[:5])}" for x, what in
                 ((missing, "missing blobs"), (extra, "unexpected blobs"), (wrong, "shape mismatches")) if x]
        raise ConversionError(f"{path} is not detectron2's MSRA ResNet-{depth}: " + "; ".join(parts))
    state = {}
    for blob, name in names.items():
        if blob in blobs:
            state[name] = torch.from_numpy(np.ascontiguousarray(blobs[blob], dtype=np.float32))
    # Affine-only BN: FrozenBatchNorm2d with mean 0 and var 1 - eps computes exactly scale * x + bias.
    for name in [n for n in state if n.endswith(".bias") and ("bn" in n or "downsample.1" in n)]:
        base = name[: -len(".bias")]
        state[f"{base}.running_mean"] = torch.zeros_like(state[name])
        state[f"{base}.running_var"] = torch.full_like(state[name], 1.0 - FROZEN_BN_EPS)
    from safetensors.torch import save as save_safetensors

    out = Path(out)
    atomic_write_bytes(out, save_safetensors(state, metadata={"source": path.name, "format": "torchvision resnet"}))
    overrides = {"model.backbone.name": f"resnet{depth}_c4", "model.backbone.weights": str(out),
                 "model.backbone.stride_in_1x1": True, "model.backbone.pixel_order": "bgr",
                 "model.backbone.pixel_mean": [v / 255 for v in D2_PIXEL_MEAN],
                 "model.backbone.pixel_std": [v / 255 for v in D2_PIXEL_STD]}
    report = {"depth": depth, "mapped": sum(1 for b in names if b in blobs),
              "total": len(blobs), "dropped_momentum": len(data) - len(blobs), "config_overrides": overrides,
              "source": path.name, "source_sha256": file_sha256(path), "seconds": round(time.perf_counter() - t0, 2)}
    atomic_write_bytes(out.with_suffix(".json"), json.dumps(report, indent=2).encode())
    return report
