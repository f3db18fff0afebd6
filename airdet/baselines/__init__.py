"""Classical, non-learned few-shot detectors with the Detector interface, for the same evaluation protocol."""
from .features import FeatureMatcher
from .template import TemplateMatcher

__all__ = ["FeatureMatcher", "TemplateMatcher"]
