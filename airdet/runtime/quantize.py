"""An int8 query graph for the ONNX Runtime engine: static quantisation (QDQ) of ``query.onnx``, the backbone and the
ROI sources, with per-channel int8 weights and uint8 activations calibrated on images you give.

    quantize_engine(model, "lite0_onnx", "lite0_int8", calibration_images)   # or: airdet export-onnx --int8 DIR

The class graph stays fp32 (its inputs are the class bank's prototypes, computed by the fp32 network), so a bank
serves both. Calibrate on frames like the ones the robot will see, never on a test set: the benchmark script uses
renderings of the base classes' training scenes.
"""
from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch

from ..defaults import SUPPORT_CONTEXT, SUPPORT_SIZE
from ..images import atomic_write_bytes, file_sha256, load_image
from ..model.airdet import AirDet
from .onnx_engine import (CLASSES_FILE, MANIFEST_FILE, QUERY_FILE, SUPPORTS_FILE, OnnxEngineError, export_onnx,
                          read_manifest)


def calibration_batches(model: AirDet, images: Iterable[np.ndarray | str | Path]) -> list[np.ndarray]:
    """Each image as the query graph's input: resized and normalised by the model's test transform, [1, 3, H, W]."""
    out = []
    for im in images:
        arr = load_image(im, what="calibration image")
        x = torch.from_numpy(arr).permute(2, 0, 1).float() / 255
        batch, _, _ = model.eval().transform([x])
        out.append(batch.numpy())
    return out


def quantize_engine(model: AirDet, out_dir: str | Path, calibration: Iterable[np.ndarray | str | Path],
                    onnx_dir: str | Path | None = None, method: str = "minmax",
                    support_crop: tuple[int, int] = (SUPPORT_SIZE, SUPPORT_CONTEXT)) -> dict:
    """Write an engine folder whose query graph is int8 (QDQ), from ``onnx_dir`` (an fp32 export of ``model``; None:
    exported here first).

    Args:
        model: the model the graphs are of (its transform prepares the calibration images).
        out_dir: the new engine folder (query.onnx int8, classes.onnx fp32, manifest.json).
        calibration: images (arrays or paths), at least one; 50-200 frames like the deployment's are typical.
        onnx_dir: an existing fp32 export of the same model.
        method: "minmax" or "percentile" (activation ranges from the calibration's extremes or its 99.999th
            percentile).

    Raises:
        ValueError: no calibration image or an unknown method.
        OnnxEngineError: onnxruntime's quantisation tools are missing, or ``onnx_dir`` is another model's.
    """
    try:
        from onnxruntime.quantization import (CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType,
                                              quantize_static)
        from onnxruntime.quantization.shape_inference import quant_pre_process
    except ImportError as e:
        raise OnnxEngineError("int8 quantisation needs onnxruntime (with its quantization tools) and onnx: "
                              "pip install 'airdet[onnx]'") from e
    methods = {"minmax": CalibrationMethod.MinMax, "percentile": CalibrationMethod.Percentile}
    if method not in methods:
        raise ValueError(f"method must be one of {sorted(methods)}, got {method!r}")
    batches = calibration_batches(model, calibration)
    if not batches:
        raise ValueError("int8 quantisation needs at least one calibration image")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(onnx_dir) if onnx_dir is not None else Path(tmp) / "fp32"
        if onnx_dir is None:
            export_onnx(model, src, support_crop=support_crop)
        manifest = read_manifest(src)

        class Reader(CalibrationDataReader):
            def __init__(self) -> None:
                self.items = iter(batches)

            def get_next(self):
                batch = next(self.items, None)
                return None if batch is None else {"image": batch}

        prepared = Path(tmp) / "query.prep.onnx"
        quant_pre_process(str(src / QUERY_FILE), str(prepared), skip_symbolic_shape=True)
        quantized = Path(tmp) / "query.int8.onnx"
        quantize_static(str(prepared), str(quantized), Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        calibrate_method=methods[method])
        atomic_write_bytes(out / QUERY_FILE, quantized.read_bytes())
        # the class and support graphs stay fp32 (copied as they are)
        others = [f for f in (CLASSES_FILE, SUPPORTS_FILE) if f in manifest["files"]]
        if src.resolve() != out.resolve():
            for f in others:
                shutil.copyfile(src / f, out / f".{f}.tmp")
                (out / f".{f}.tmp").replace(out / f)
    manifest["quantized"] = {"query": "int8 QDQ (per-channel int8 weights, uint8 activations)",
                             "calibration_images": len(batches), "method": method}
    manifest["files"] = {f: {"bytes": (out / f).stat().st_size, "sha256": file_sha256(out / f)}
                         for f in (QUERY_FILE, *others)}
    atomic_write_bytes(out / MANIFEST_FILE, (json.dumps(manifest, indent=2) + "\n").encode())
    return manifest
