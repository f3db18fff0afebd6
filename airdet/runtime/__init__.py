"""Inference engines beside PyTorch: AirDet exported as ONNX graphs that take the class bank as inputs.

This package builds on ``airdet.model`` and ``airdet.structures`` only; ``Detector(engine="onnxruntime")`` loads it
when asked for (nothing else in the package imports it).
"""
from .onnx_engine import OnnxEngineError, OnnxRuntimeEngine, export_onnx, read_manifest

__all__ = ["OnnxEngineError", "OnnxRuntimeEngine", "export_onnx", "read_manifest"]
