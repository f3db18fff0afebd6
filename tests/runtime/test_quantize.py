"""The int8 query graph: quantised from an fp32 export, loaded by the same engine, close to fp32, and refused with a
clear error where ONNX Runtime cannot run it."""
import json

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime", reason="onnxruntime not installed: pip install 'airdet[onnx]'")

from airdet.runtime import OnnxEngineError, OnnxRuntimeEngine, export_onnx  # noqa: E402
from airdet.runtime.quantize import quantize_engine  # noqa: E402
from tests.conftest import build_tiny  # noqa: E402


@pytest.fixture(scope="module")
def engines(tmp_path_factory):
    torch.manual_seed(0)
    model = build_tiny().eval()
    root = tmp_path_factory.mktemp("int8")
    export_onnx(model, root / "fp32", sample_size=(240, 320))
    rng = np.random.default_rng(0)
    calibration = [rng.integers(0, 255, (240, 320, 3), dtype=np.uint8) for _ in range(4)]
    quantize_engine(model, root / "int8", calibration, onnx_dir=root / "fp32")
    return model, root


def test_the_int8_folder_is_a_verified_engine_of_the_same_model(engines):
    model, root = engines
    manifest = json.loads((root / "int8" / "manifest.json").read_text())
    fp32 = json.loads((root / "fp32" / "manifest.json").read_text())
    assert manifest["quantized"]["calibration_images"] == 4 and manifest["fingerprint"] == fp32["fingerprint"]
    assert manifest["files"]["query.onnx"]["bytes"] < fp32["files"]["query.onnx"]["bytes"]
    assert manifest["files"]["classes.onnx"] == fp32["files"]["classes.onnx"]  # the class graph stays fp32
    engine = OnnxRuntimeEngine(model, root / "int8")  # checks every file against the manifest
    batch, _, _ = model.transform([torch.rand(3, 240, 320, generator=torch.Generator().manual_seed(0))])
    got, want = engine.run_query(batch), OnnxRuntimeEngine(model, root / "fp32").run_query(batch)
    # quantised maps follow the fp32 ones (a random tiny network: loose, but far from noise; the deepest map,
    # roi_res5 and its query maps, correlate 0.86-0.88 on one machine and above 0.9 on another: ONNX Runtime's int8 kernels differ by CPU)
    for name in want:
        corr = np.corrcoef(got[name].ravel(), want[name].ravel())[0, 1]
        assert corr > 0.8, (name, corr)


def test_no_calibration_image_is_refused(engines):
    model, root = engines
    with pytest.raises(ValueError, match="at least one calibration image"):
        quantize_engine(model, root / "none", [], onnx_dir=root / "fp32")


def test_a_graph_onnxruntime_cannot_load_is_refused_naming_the_int8_export(engines, monkeypatch):
    import onnxruntime

    model, root = engines

    def refuse(path, *args, **kwargs):
        raise RuntimeError("[ONNXRuntimeError] : 9 : NOT_IMPLEMENTED : Could not find an implementation for "
                           "QLinearConv(10) node")
    monkeypatch.setattr(onnxruntime, "InferenceSession", refuse)
    with pytest.raises(OnnxEngineError, match="cannot load it .*NOT_IMPLEMENTED.*re-export without --int8"):
        OnnxRuntimeEngine(model, root / "int8")
