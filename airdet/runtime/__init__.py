"""Inference engines beside eager PyTorch: AirDet exported as ONNX graphs that take the class bank as inputs, and
PyTorch with a compiled query backbone.

This package builds on ``airdet.model`` and ``airdet.structures`` only; ``Detector(engine="onnxruntime")`` loads it
when asked for (nothing else in the package imports it).
"""
from .compiled import CompiledTorchEngine
from .onnx_engine import OnnxEngineError, OnnxRuntimeEngine, export_onnx, read_manifest

__all__ = ["CompiledTorchEngine", "OnnxEngineError", "OnnxRuntimeEngine", "export_onnx", "read_manifest"]
