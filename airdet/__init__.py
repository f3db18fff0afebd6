"""AirDet: few-shot object detection without fine-tuning (ECCV 2022), for robots and researchers."""
from .api import Detector
from .build import build_model
from .structures import ClassPrototypes, Detections

__version__ = "0.1.0"
__all__ = ["Detector", "Detections", "ClassPrototypes", "build_model", "__version__"]
