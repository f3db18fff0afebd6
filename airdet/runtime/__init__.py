"""Inference engines: eager PyTorch, PyTorch with a compiled query backbone, and AirDet exported as ONNX graphs that
take the class bank as inputs, all behind one ``Engine`` protocol and built by ``open_engine``.

This package builds on ``airdet.model``, ``airdet.structures`` and ``airdet.checkpoint`` only; ``Detector`` loads it
(nothing else below the API imports it). onnxruntime itself is imported when an ONNX engine is opened.
"""
from .compiled import CompiledTorchEngine
from .engine import ENGINES, Engine, TorchEngine, default_onnx_dir, open_engine
from .onnx_engine import OnnxEngineError, OnnxRuntimeEngine, export_onnx, read_manifest

__all__ = ["ENGINES", "CompiledTorchEngine", "Engine", "OnnxEngineError", "OnnxRuntimeEngine", "TorchEngine", "default_onnx_dir",
           "export_onnx", "open_engine", "read_manifest"]
