"""The engine protocol: what runs ``Detector.detect``, and the one place that builds an engine by name.

Every engine composes the model's own inference stages (``airdet.model.airdet``): eager PyTorch calls them
directly, the compiled engine with its compiled backbone, the ONNX Runtime engine through graphs traced from them.
The prototypes are the same network's in every engine (within float rounding), so one class bank serves them all.
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Protocol, runtime_checkable

from torch import Tensor

from ..checkpoint import model_fingerprint
from ..defaults import ENGINES, SUPPORT_CONTEXT, SUPPORT_SIZE
from ..model.airdet import AirDet
from ..structures import ClassPrototypes, NegativeInputs



@runtime_checkable
class Engine(Protocol):
    """An inference engine for one model.

    Attributes:
        name: one of ``ENGINES``.
        support_backbone: what computes the support crops' backbone maps for ``AirDet.encode_supports`` (None: the
            model's own eager backbone).
    """

    name: str
    support_backbone: Callable[[Tensor], dict[str, Tensor]] | None

    def detect(self, images: list[Tensor], prototypes: ClassPrototypes, score_threshold: float | None = None,
               size: tuple[int, int] | None = None, negatives: NegativeInputs | None = None
               ) -> list[dict[str, Tensor]]:
        """Detect all N classes of ``prototypes`` in every image ([3, H, W] RGB in [0, 1]): per image "boxes"
        [D, 4] XYXY in input pixels, "scores" [D], "labels" [D] (indices into the prototypes), by score. ``size``:
        the query's (short side, long-side cap) instead of the model's test scale; ``negatives``: also
        "negative_logits" and "class_logits" [D] (``AirDet.score_negatives``)."""
        ...


class TorchEngine:
    """Eager PyTorch: ``AirDet.detect`` itself."""

    name = "torch"
    support_backbone = None

    def __init__(self, model: AirDet) -> None:
        self.model = model.eval()

    def detect(self, images: list[Tensor], prototypes: ClassPrototypes, score_threshold: float | None = None,
               size: tuple[int, int] | None = None, negatives: NegativeInputs | None = None
               ) -> list[dict[str, Tensor]]:
        return self.model.detect(images, prototypes, score_threshold=score_threshold, size=size, negatives=negatives)


def default_onnx_dir(model: AirDet, fingerprint: str | None = None) -> Path:
    """Where ``open_engine`` keeps a model's exported graphs when no folder is given: one folder per model and
    inference settings (they are baked into the graphs), so switching a setting back and forth exports once each."""
    import hashlib
    import json

    from .onnx_engine import inference_settings

    settings = hashlib.sha256(json.dumps(inference_settings(model), sort_keys=True).encode()).hexdigest()[:8]
    return Path.home() / ".cache" / "airdet" / "onnx" / f"{fingerprint or model_fingerprint(model)}-{settings}"


def open_engine(name: str, model: AirDet, onnx_dir: str | Path | None = None,
                support_crop: tuple[int, int] = (SUPPORT_SIZE, SUPPORT_CONTEXT), fingerprint: str | None = None
                ) -> Engine:
    """The engine ``name`` for ``model``.

    Args:
        name: "torch", "torch-compile" (the query backbone compiled by ``torch.compile``; the first frame of each
            image size compiles) or "onnxruntime" (CPU only).
        model: the model, in eval mode.
        onnx_dir: with "onnxruntime", the folder ``airdet export-onnx`` wrote; None exports once into
            ``default_onnx_dir(model)`` and reuses it while it is intact and traced from this package's code.
        support_crop: (side, context) of the support crops, recorded in an export (``export_onnx``).
        fingerprint: the model's ``model_fingerprint``, when the caller has it (it hashes every weight).

    Raises:
        ValueError: an unknown name, ``onnx_dir`` with another engine, or "onnxruntime" off the CPU.
        OnnxEngineError: a given ``onnx_dir`` that is missing, damaged or another model's.
    """
    if name not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {name!r}")
    if onnx_dir is not None and name != "onnxruntime":
        raise ValueError(f"onnx_dir goes with engine='onnxruntime', not {name!r}")
    if name == "torch":
        return TorchEngine(model)
    if name == "torch-compile":
        from .compiled import CompiledTorchEngine

        return CompiledTorchEngine(model)
    device = next(model.parameters()).device
    if device.type != "cpu":
        raise ValueError(f"the onnxruntime engine runs on the CPU; this model is on {device}")
    from .onnx_engine import OnnxEngineError, OnnxRuntimeEngine, code_hash, export_onnx, inference_settings, \
        read_manifest

    if onnx_dir is None:
        onnx_dir = default_onnx_dir(model, fingerprint)
        # (re-)exported when missing, damaged, or traced from other code than this package's
        try:
            manifest = read_manifest(onnx_dir)
            stale = manifest.get("code") != code_hash() or manifest.get("settings") != inference_settings(model)
        except OnnxEngineError:
            stale = True
        if stale:
            export_onnx(model, onnx_dir, support_crop=support_crop)
    return OnnxRuntimeEngine(model, onnx_dir, fingerprint=fingerprint)
