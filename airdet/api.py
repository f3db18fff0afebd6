"""The user-facing detector: register classes from a few boxes at run time, then detect them. No training."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .build import build_model, query_scales_of
from .checkpoint import load_checkpoint, model_fingerprint, save_checkpoint
from .classes import ClassRegistry, read_header
from .config import AirDetConfig, load_config
from .defaults import SCORE_THRESHOLD
from .model.airdet import AirDet
from .model.transform import to_unit_float
from .runtime.engine import ENGINES, Engine, open_engine
from .structures import ClassPrototypes, Detections, NegativeInputs, check_score_threshold


def _check_image_tensors(images: Tensor | Sequence[Tensor]) -> list[Tensor]:
    if isinstance(images, Tensor):
        if images.dim() != 4:
            raise ValueError(f"images: expected a [B, 3, H, W] tensor or a list of [3, H, W] tensors, got a tensor of "
                             f"shape {tuple(images.shape)}")
        images = list(images)
    elif images is None or isinstance(images, (str, bytes)) or not isinstance(images, Sequence):
        raise ValueError(f"images: expected a [B, 3, H, W] tensor or a list of [3, H, W] tensors, got "
                         f"{type(images).__name__}")
    for i, im in enumerate(images):
        if not isinstance(im, Tensor) or im.dim() != 3 or im.shape[0] != 3 or min(im.shape[1:]) < 1:
            what = tuple(im.shape) if isinstance(im, Tensor) else type(im).__name__
            raise ValueError(f"images[{i}]: expected a [3, H, W] RGB tensor, got {what}")
        if not im.is_floating_point():
            raise ValueError(f"images[{i}]: expected floats in [0, 1], got dtype {im.dtype} (divide uint8 by 255)")
    return list(images)


class Detector(ClassRegistry):
    """Few-shot detector with a run-time class bank (``ClassRegistry``: add_class, add_shots, load / save_classes).

    Example:
        >>> det = Detector.from_pretrained("airdet_lite0")  # the shipped, trained model
        >>> det.add_class("helmet", images=[a, b, c], boxes=[[10, 20, 110, 200], [5, 5, 90, 80], [0, 0, 50, 60]])
        >>> dets = det.detect(frame, score_threshold=0.3)
        >>> dets.boxes_xyxy, dets.scores, dets.names

    Args:
        model: an AirDet model (put in eval mode here).
        config: its resolved config.
        device: where to run.
        engine: what runs ``detect``: "torch" (this model), "torch-compile" (this model with its query backbone
            compiled by ``torch.compile``: the first frame of each image size compiles, about a minute and a half),
            or "onnxruntime" (the model exported as two ONNX graphs that take the class bank's prototypes as
            inputs, CPU only; it also runs the support crops' backbone in add_class); see ``airdet.runtime``. The
            prototypes are the same network's in every engine (within float rounding), so a class bank serves them
            all.
        onnx_dir: the folder ``airdet export-onnx`` wrote for this model; with engine="onnxruntime" and no folder,
            the model is exported once into ``~/.cache/airdet/onnx/<fingerprint>/`` and reused from there.
    """

    ENGINES = ENGINES

    def __init__(self, model: AirDet, config: AirDetConfig, device: str | torch.device = "cpu",
                 engine: str = "torch", onnx_dir: str | Path | None = None) -> None:
        super().__init__()
        self.device = torch.device(device)
        self._bank_device = self.device
        self.model = model.eval().to(self.device)
        self.config = config
        self.fingerprint = model_fingerprint(self.model)
        self.model_name = config.name  # named in class-bank files and in the errors about them
        self.support_size = config.model.input.support_size
        self.support_context = config.model.input.support_context
        self.query_scales = query_scales_of(config)
        self._layout: dict[str, tuple[int, ...]] | None = None
        self._engine: Engine
        self.set_engine(engine, onnx_dir)

    @property
    def engine(self) -> str:
        """The name of the engine that runs ``detect`` (one of ``ENGINES``)."""
        return self._engine.name

    def set_engine(self, engine: str, onnx_dir: str | Path | None = None) -> None:
        """Switch what runs ``detect`` (see the class's ``engine`` argument); the class bank is kept."""
        # onnxruntime and torch.compile load only when asked for
        self._engine = open_engine(engine, self.model, onnx_dir, (self.support_size, self.support_context),
                                   fingerprint=self.fingerprint)

    @classmethod
    def from_preset(cls, name: str = "airdet_lite0", device: str | torch.device = "cpu",
                    overrides: list[str] | None = None, engine: str = "torch",
                    onnx_dir: str | Path | None = None) -> Detector:
        """A detector built from a preset (ImageNet backbone where available; heads untrained)."""
        cfg = load_config(name, overrides)
        return cls(build_model(cfg.model), cfg, device, engine, onnx_dir)

    @classmethod
    def from_pretrained(cls, name: str = "airdet_lite0", device: str | torch.device = "cpu", engine: str = "torch",
                        onnx_dir: str | Path | None = None, overrides: list[str] | None = None) -> Detector:
        """The trained model that ships with the package (``airdet_lite0``: trained on the synthetic benchmark's
        base classes, see docs/results.md). Works offline. ``overrides``: inference settings, as in
        ``from_checkpoint``."""
        from .pretrained import pretrained_path

        return cls.from_checkpoint(pretrained_path(name), device, engine=engine, onnx_dir=onnx_dir,
                                   overrides=overrides)

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu", verify: bool = True,
                        engine: str = "torch", onnx_dir: str | Path | None = None,
                        overrides: list[str] | None = None) -> Detector:
        """A detector from a safetensors checkpoint and the JSON config beside it (whose SHA-256 of the weights is
        checked; ``verify=False`` loads changed weights anyway, with a warning). ``overrides``: dotted
        ``key=value`` config changes applied before the model is built (inference settings such as
        ``model.rpn.post_nms_top_n_test=50``). Raises CheckpointError."""
        model, cfg = load_checkpoint(path, device, verify=verify, overrides=overrides)
        det = cls(model, cfg, device, engine, onnx_dir)
        det.model_name = f"{cfg.name} ({Path(path).name})"
        return det

    def save(self, path: str | Path, half: bool = False) -> Path:
        """Save the model (not the classes; see ``save_classes``)."""
        return save_checkpoint(path, self.model, self.config, half=half)

    @classmethod
    def from_onnx(cls, onnx_dir: str | Path, threads: int | None = None, verify: bool = True) -> Any:
        """The torch-free detector over graphs ``airdet export-onnx`` wrote (``airdet.runtime.OnnxDetector``): the
        same class-bank and detection API, for machines that carry ONNX Runtime but not torch."""
        from .runtime.onnx_detector import OnnxDetector

        return OnnxDetector(onnx_dir, threads=threads, verify=verify)

    @torch.no_grad()
    def _encode(self, crops: np.ndarray, crop_boxes: np.ndarray) -> tuple[ClassPrototypes, np.ndarray]:
        """Support crops [K, S, S, 3] uint8 and boxes [K, 4] -> (the class's prototype, each shot's res4 RPN kernel
        [K, C4]). An engine may run the support backbone itself (the same network, faster)."""
        x = to_unit_float(torch.from_numpy(np.ascontiguousarray(crops)).permute(0, 3, 1, 2)[None], self.device)
        b = torch.from_numpy(np.asarray(crop_boxes, np.float32))[None].to(self.device)
        prototype, shots = self.model.encode_shots(x, b, self._engine.support_backbone)
        return prototype.detach(), shots[0].detach().cpu().numpy()

    @torch.no_grad()
    def prototype_layout(self) -> dict[str, tuple[int, ...]]:
        """The shape of one class's prototype tensors (bank tensor name -> shape without the class axis), from one
        encoding of a blank support; cached. Bank files are checked against it."""
        if self._layout is None:
            s = self.config.model.input.support_size
            crops = torch.zeros(1, 1, 3, s, s, device=self.device)
            boxes = torch.tensor([[[s * 0.25, s * 0.25, s * 0.75, s * 0.75]]], device=self.device)
            p = self.model.encode_supports(crops, boxes)
            self._layout = {"roi": tuple(p.roi.shape[1:]),
                            **{f"kernel.{k}": tuple(v.shape[1:]) for k, v in p.rpn_kernels.items()}}
        return self._layout

    def _bank_fingerprint(self, path: str | Path) -> str:
        try:
            theirs = read_header(path).get("model_fingerprint")
        except (OSError, ValueError):
            return self.fingerprint  # ClassBank.read names the problem
        if theirs != self.fingerprint and theirs == model_fingerprint(self.model, legacy=True):
            return theirs  # a bank written before the fingerprint summed in float64
        return self.fingerprint

    def _prepare(self, image: np.ndarray) -> Tensor:
        return to_unit_float(torch.from_numpy(image).permute(2, 0, 1), self.device)

    @torch.no_grad()
    def detect_torch(self, images: Tensor | list[Tensor], score_threshold: float = SCORE_THRESHOLD) -> list[Detections]:
        """Batched detection on tensors: [B, 3, H, W] or a list of [3, H_i, W_i], RGB floats in [0, 1].

        Args:
            images: the query images, on any device (moved to the detector's).
            score_threshold: keep detections scoring at least this, in [0, 1].

        Returns:
            One Detections per image (an empty list for an empty batch).

        Raises:
            ValueError: a tensor that is not a float image of 3 channels, or a threshold outside [0, 1].
            RuntimeError: no class is registered.
        """
        check_score_threshold(score_threshold)
        images = _check_image_tensors(images)
        return self._detect_prepared([im.to(self.device) for im in images], float(score_threshold))

    @torch.no_grad()
    def _run_at(self, images: list[np.ndarray] | list[Tensor], prototypes: ClassPrototypes, score_threshold: float,
                size: tuple[int, int] | None = None, negatives: NegativeInputs | None = None
                ) -> list[tuple[np.ndarray, ...]]:
        tensors = [to_unit_float(torch.from_numpy(np.ascontiguousarray(im)).permute(2, 0, 1), self.device)
                   if isinstance(im, np.ndarray) else im for im in images]
        if negatives is not None:
            negatives = NegativeInputs(*(torch.as_tensor(x).to(self.device)
                                         for x in (negatives.roi, negatives.guards, negatives.slack)))
        out = self._engine.detect(tensors, prototypes.to(self.device), score_threshold=score_threshold, size=size,
                                  negatives=negatives)
        keys = ("boxes", "scores", "labels") + (("negative_logits", "class_logits") if negatives is not None else ())
        return [tuple(d[k].cpu().numpy() for k in keys) for d in out]


def open_detector(checkpoint: str | Path | None = None, preset: str | None = None, device: str = "cpu",
                  engine: str = "torch", onnx_dir: str | Path | None = None,
                  overrides: list[str] | None = None) -> Detector:
    """The detector the shell's model options name: a checkpoint, a preset (untrained heads) or, with neither, the
    shipped ``airdet_lite0`` (the one fallback of every command); ``engine``, ``onnx_dir`` and config
    ``overrides`` as in ``Detector``."""
    if checkpoint and preset:
        raise ValueError("give --checkpoint or --preset, not both")
    if onnx_dir and engine != "onnxruntime":
        raise ValueError("--onnx-dir goes with --engine onnxruntime")
    if checkpoint:
        return Detector.from_checkpoint(checkpoint, device, engine=engine, onnx_dir=onnx_dir, overrides=overrides)
    if preset:
        return Detector.from_preset(preset, device, overrides=overrides, engine=engine, onnx_dir=onnx_dir)
    return Detector.from_pretrained("airdet_lite0", device, engine=engine, onnx_dir=onnx_dir, overrides=overrides)
