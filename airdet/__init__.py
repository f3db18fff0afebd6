"""AirDet: few-shot object detection without fine-tuning (ECCV 2022), for robots and researchers.

The public names are imported on first use (PEP 562), so that ``import airdet`` (and ``airdet --help``) does not
pay for importing torch.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .version import __version__
__all__ = ["Detector", "Detections", "ClassPrototypes", "build_model", "__version__"]

_LAZY = {"Detector": ".api", "Detections": ".structures", "ClassPrototypes": ".structures", "build_model": ".build"}

if TYPE_CHECKING:
    from .api import Detector
    from .build import build_model
    from .structures import ClassPrototypes, Detections


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value  # later lookups skip this hook
        return value
    raise AttributeError(f"module 'airdet' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(list(globals()) + list(_LAZY))
