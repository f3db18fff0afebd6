"""``airdet.load``: the one way to open a detector from whatever names it: a shipped model's name, a checkpoint or
an exported ONNX folder. The explicit constructors (``Detector.from_pretrained``, ``from_checkpoint``,
``from_preset``, ``from_onnx``) stay for code that knows which it has.

    >>> det = airdet.load()                          # the shipped airdet_lite0
    >>> det = airdet.load("run/model.safetensors")   # a checkpoint (its JSON config beside it)
    >>> det = airdet.load("airdet_onnx/")            # graphs from `airdet export-onnx`: no torch needed
"""
from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

from .defaults import PROFILES


def load(source: str | Path = "airdet_lite0", device: str = "cpu", engine: str | None = None,
         profile: str | None = None, overrides: list[str] | None = None) -> Any:
    """A detector from ``source``.

    Args:
        source: an exported folder (holding ``manifest.json``: the torch-free ``OnnxDetector``), a checkpoint file
            (``.safetensors`` with its JSON config), or the name of a model that ships with the package.
        device: torch device (a checkpoint or shipped model).
        engine: "torch", "torch-compile" or "onnxruntime" (a checkpoint or shipped model; default torch).
        profile: a named setting (``airdet.defaults.PROFILES``), applied before ``overrides``.
        overrides: dotted ``key=value`` config changes; on an exported folder only the run-time keys (the query
            scales, ``airdet.query_scales.RUNTIME_KEYS``).

    Returns:
        ``Detector`` or, for an exported folder, ``OnnxDetector``: the same class-bank and detection API.

    Raises:
        FileNotFoundError: a path that does not exist.
        KeyError: a name that is neither a path nor a shipped model (the message lists them).
        ValueError: an unknown profile, or ``device`` / ``engine`` given with an exported folder.
    """
    if profile is not None and profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose from {sorted(PROFILES)}")
    wanted = [*(PROFILES[profile] if profile else ()), *(overrides or [])]
    path = Path(source)
    if path.is_dir():
        if device != "cpu" or engine not in (None, "onnxruntime"):
            raise ValueError(f"{source} is an exported folder: it runs on ONNX Runtime on the CPU (drop device and "
                             f"engine)")
        from .runtime.onnx_detector import OnnxDetector

        det = OnnxDetector(path)
        if wanted:
            det.apply_overrides(wanted)
        return det
    looks_like_path = path.suffix or len(path.parts) > 1
    if looks_like_path and not path.exists():
        raise FileNotFoundError(f"no checkpoint or exported folder at {source}")
    if importlib.util.find_spec("torch") is None:
        raise ImportError(f"{source}: a checkpoint needs torch (pip install 'airdet[torch]'); this install runs "
                          f"exported folders only: airdet.load(DIR) with DIR from `airdet export-onnx`")
    from .api import Detector

    kwargs = dict(engine=engine or "torch", overrides=wanted or None)
    if looks_like_path:
        return Detector.from_checkpoint(path, device, **kwargs)
    return Detector.from_pretrained(str(source), device, **kwargs)
