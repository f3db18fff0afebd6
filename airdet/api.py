"""The user-facing detector: register classes from a few boxes at run time, then detect them. No training."""
from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from .build import build_airdet
from .checkpoint import load_checkpoint, model_fingerprint, save_checkpoint
from .class_bank import ClassBank
from .config import AirDetConfig, load_config
from .data.support import crop_support
from .io import ImageLike, load_image
from .model.airdet import AirDet
from .structures import Detections


def _check_box(box: Sequence[float], height: int, width: int, what: str) -> np.ndarray:
    try:
        b = np.asarray(box, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what}: a box must be 4 numbers [x1, y1, x2, y2], got {box!r}") from e
    if b.shape != (4,) or not np.isfinite(b).all():
        raise ValueError(f"{what}: a box must be 4 finite numbers [x1, y1, x2, y2], got {box!r}")
    x1, y1, x2, y2 = b
    if x2 <= x1 or y2 <= y1:
        raise ValueError(f"{what}: box {b.tolist()} has zero area (need x2 > x1 and y2 > y1)")
    if x1 < 0 or y1 < 0 or x2 > width or y2 > height:
        raise ValueError(f"{what}: box {b.tolist()} lies outside the {width}x{height} image")
    return b


class Detector:
    """Few-shot detector with a run-time class bank.

    Example:
        >>> det = Detector.from_pretrained("airdet_lite0")  # the shipped, trained model
        >>> det.add_class("helmet", images=[a, b, c], boxes=[[10, 20, 110, 200], [5, 5, 90, 80], [0, 0, 50, 60]])
        >>> dets = det.detect(frame, score_threshold=0.3)
        >>> dets.boxes_xyxy, dets.scores, dets.names

    Args:
        model: an AirDet model (put in eval mode here).
        config: its resolved config.
        device: where to run.
    """

    def __init__(self, model: AirDet, config: AirDetConfig, device: str | torch.device = "cpu") -> None:
        self.device = torch.device(device)
        self.model = model.eval().to(self.device)
        self.config = config
        self.fingerprint = model_fingerprint(self.model)
        self._bank = ClassBank()

    @classmethod
    def from_preset(cls, name: str = "airdet_lite0", device: str | torch.device = "cpu",
                    overrides: list[str] | None = None) -> Detector:
        """A detector built from a preset (ImageNet backbone where available; heads untrained)."""
        cfg = load_config(name, overrides)
        return cls(build_airdet(cfg.model), cfg, device)

    @classmethod
    def from_pretrained(cls, name: str = "airdet_lite0", device: str | torch.device = "cpu") -> Detector:
        """The trained model that ships with the package (``airdet_lite0``: trained on the synthetic benchmark's
        base classes, see docs/results.md). Works offline."""
        from .pretrained import pretrained_path

        return cls.from_checkpoint(pretrained_path(name), device)

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu") -> Detector:
        """A detector from a safetensors checkpoint and the JSON config beside it."""
        model, cfg = load_checkpoint(path, device)
        return cls(model, cfg, device)

    def save(self, path: str | Path, half: bool = False) -> Path:
        """Save the model (not the classes; see ``save_classes``)."""
        return save_checkpoint(path, self.model, self.config, half=half)

    @property
    def classes(self) -> list[str]:
        """Registered class names, in registration order (= the label order of detections)."""
        return self._bank.names

    @torch.no_grad()
    def add_class(self, name: str, images: Sequence[ImageLike] | ImageLike,
                  boxes: Sequence[Sequence[float]], replace: bool = False) -> None:
        """Register a class from K shots: one box per support image. Encodes the supports once; no training.

        Args:
            name: class name (non-empty string).
            images: K support images (paths, PIL images or HWC arrays; gray, RGBA and 16-bit are converted).
                A single image with a single box is accepted too.
            boxes: K boxes, XYXY in pixels of their images (one per image).
            replace: replace a class of the same name instead of raising.

        Raises:
            ValueError: an empty or mismatched support list, a box outside its image or of zero area, an
                undecodable image, a duplicate name without ``replace``. The class bank is then unchanged.
        """
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"class name must be a non-empty string, got {name!r}")
        if not replace and name in self._bank:
            raise ValueError(f"class {name!r} is already registered; pass replace=True to replace it")
        if isinstance(images, (str, Path, np.ndarray)) or hasattr(images, "convert"):
            images = [images]
            if len(boxes) == 4 and all(isinstance(v, (int, float, np.number)) for v in boxes):
                boxes = [boxes]
        images, boxes = list(images), list(boxes)
        if not images:
            raise ValueError(f"class {name!r}: the support list is empty; give at least one image and box")
        if len(images) != len(boxes):
            raise ValueError(f"class {name!r}: {len(images)} images but {len(boxes)} boxes (one box per image)")
        size, context = self.config.model.input.support_size, self.config.model.input.support_context
        crops, crop_boxes = [], []
        for i, (img, box) in enumerate(zip(images, boxes)):
            arr = load_image(img, what=f"class {name!r} support {i}")
            b = _check_box(box, arr.shape[0], arr.shape[1], f"class {name!r} support {i}")
            crop, cb = crop_support(arr, b, size, context)
            crops.append(torch.from_numpy(crop).permute(2, 0, 1))
            crop_boxes.append(torch.from_numpy(cb))
        crops_t = torch.stack(crops)[None].to(self.device, torch.float32) / 255.0  # [1, K, 3, S, S]
        boxes_t = torch.stack(crop_boxes)[None].to(self.device)
        prototype = self.model.encode_supports(crops_t, boxes_t).detach()
        self._bank.add(name, prototype, shots=len(images), replace=replace)

    def remove_class(self, name: str) -> None:
        """Unregister a class. Raises KeyError if there is none of that name."""
        self._bank.remove(name)

    def save_classes(self, path: str | Path) -> None:
        """Write the class bank (safetensors, atomically), tagged with this model's fingerprint."""
        self._bank.save(path, self.fingerprint)

    def load_classes(self, path: str | Path, merge: bool = False) -> None:
        """Load a class bank saved by this model: replaces the registered classes (or adds to them with ``merge``).

        Raises:
            ClassBankError: a corrupt file or one made by a different model (the bank is then unchanged).
        """
        items = ClassBank.read(path, self.fingerprint, self.device)
        if merge:
            for n, p, s in items:
                self._bank.add(n, p, s, replace=True)
        else:
            self._bank.replace_all(items)

    def detect(self, image: ImageLike, score_threshold: float = 0.3) -> Detections:
        """Detect every registered class in one image.

        Args:
            image: path, PIL image or HWC array (converted like supports).
            score_threshold: keep detections scoring at least this.

        Returns:
            Detections with boxes XYXY in the image's pixels, sorted by score.
        """
        return self.detect_batch([image], score_threshold)[0]

    def detect_batch(self, images: Sequence[ImageLike], score_threshold: float = 0.3) -> list[Detections]:
        """``detect`` for several images at once."""
        tensors = [torch.from_numpy(load_image(im, what=f"query image {i}")).permute(2, 0, 1)
                   for i, im in enumerate(images)]
        return self.detect_torch([t.to(self.device, torch.float32) / 255.0 for t in tensors], score_threshold)

    @torch.no_grad()
    def detect_torch(self, images: Tensor | list[Tensor], score_threshold: float = 0.3) -> list[Detections]:
        """Batched detection on tensors: [B, 3, H, W] or a list of [3, H_i, W_i], RGB floats in [0, 1].

        Raises:
            RuntimeError: no class is registered.
        """
        if not math.isfinite(score_threshold):
            raise ValueError(f"score_threshold must be a finite number, got {score_threshold}")
        names, prototypes = self._bank.snapshot()
        if prototypes is None:
            raise RuntimeError("no class registered: call add_class(name, images, boxes) or load_classes(path) first")
        images = list(images)
        results = self.model.detect(images, prototypes)
        out = []
        for det in results:
            keep = det["scores"] >= score_threshold
            out.append(Detections(det["boxes"][keep].cpu().numpy().astype(np.float32),
                                  det["scores"][keep].cpu().numpy().astype(np.float32),
                                  det["labels"][keep].cpu().numpy().astype(np.int64), list(names)))
        return out
