"""The files that ship inside the package: the trained ``airdet_lite0`` model and the small demo set."""
from __future__ import annotations

from pathlib import Path

ASSETS = Path(__file__).parent / "assets"
MODELS = {"airdet_lite0": ASSETS / "models" / "airdet_lite0.safetensors"}
DEMO_SET = ASSETS / "demo"


def pretrained_path(name: str = "airdet_lite0") -> Path:
    """Path of a shipped model; raises with the available names if ``name`` is not one."""
    if name not in MODELS:
        raise KeyError(f"no shipped model {name!r}; shipped: {sorted(MODELS)} (presets without weights: "
                       f"Detector.from_preset)")
    path = MODELS[name]
    if not path.is_file():
        raise FileNotFoundError(f"the shipped model file {path} is missing: reinstall airdet, or on a git clone "
                                f"check that the file was checked out")
    return path
