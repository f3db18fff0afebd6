"""The files that ship inside the package: the trained models (listed in ``build.SHIPPED_WEIGHTS``) and the small
demo set."""
from __future__ import annotations

from pathlib import Path

DEMO_SET = Path(__file__).parent / "assets" / "demo"


def pretrained_path(name: str = "airdet_lite0") -> Path:
    """Path of a shipped model; raises with the available names if ``name`` is not one."""
    from .build import SHIPPED_WEIGHTS

    if name not in SHIPPED_WEIGHTS:
        raise KeyError(f"no shipped model {name!r}; shipped: {sorted(SHIPPED_WEIGHTS)} (presets without weights: "
                       f"Detector.from_preset)")
    path = SHIPPED_WEIGHTS[name]
    if not path.is_file():
        raise FileNotFoundError(f"the shipped model file {path} is missing: reinstall airdet, or on a git clone "
                                f"check that the file was checked out")
    return path
