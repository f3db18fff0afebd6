"""Inference engines: eager PyTorch, PyTorch with a compiled query backbone, and AirDet exported as ONNX graphs that
take the class bank as inputs, all behind one ``Engine`` protocol and built by ``open_engine``; and
``OnnxDetector``, the torch-free detector over those graphs.

This package builds on ``airdet.model``, ``airdet.structures`` and ``airdet.checkpoint`` only; ``Detector`` loads it
(nothing else below the API imports it). Names load on first use (PEP 562): ``OnnxDetector``, ``graph_files`` and
``preprocess`` import no torch, so the runtime install (``pip install 'airdet[runtime]'``) can use them;
onnxruntime itself is imported when an ONNX engine is opened.
"""
from __future__ import annotations

import importlib
from typing import Any

_LAZY = {"CompiledTorchEngine": ".compiled", "ENGINES": ".engine", "Engine": ".engine", "TorchEngine": ".engine",
         "default_onnx_dir": ".engine", "open_engine": ".engine", "OnnxRuntimeEngine": ".onnx_engine",
         "export_onnx": ".onnx_engine", "OnnxEngineError": ".graph_files", "read_manifest": ".graph_files",
         "OnnxDetector": ".onnx_detector"}
__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'airdet.runtime' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(list(globals()) + list(_LAZY))
