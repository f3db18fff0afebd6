"""AirDet: few-shot object detection without fine-tuning (ECCV 2022), for robots and researchers.

The public names are imported on first use (PEP 562), so that ``import airdet`` (and ``airdet --help``) does not
pay for importing torch. Without torch (``pip install 'airdet[runtime]'``), ``airdet.Detector`` is
``OnnxDetector``: ``Detector.from_onnx(DIR)`` gives the same API either way.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .version import __version__
__all__ = ["load", "Detector", "OnnxDetector", "Detections", "ClassPrototypes", "build_model", "__version__"]

_LAZY = {"load": ".opening", "Detector": ".api", "Detections": ".structures", "ClassPrototypes": ".structures", "build_model": ".build",
         "OnnxDetector": ".runtime.onnx_detector"}

if TYPE_CHECKING:
    from .api import Detector
    from .build import build_model
    from .opening import load
    from .runtime.onnx_detector import OnnxDetector
    from .structures import ClassPrototypes, Detections


def _torch_missing() -> bool:
    import importlib.util

    return importlib.util.find_spec("torch") is None


def __getattr__(name: str) -> Any:
    if name == "Detector" and _torch_missing():
        # the runtime install (no torch): Detector.from_onnx(DIR) runs the same code on either install
        from .runtime.onnx_detector import OnnxDetector

        globals()[name] = OnnxDetector
        return OnnxDetector
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value  # later lookups skip this hook
        return value
    raise AttributeError(f"module 'airdet' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(list(globals()) + list(_LAZY))
