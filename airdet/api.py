"""The user-facing detector: register classes from a few boxes at run time, then detect them. No training."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from .build import build_model
from .checkpoint import load_checkpoint, model_fingerprint, save_checkpoint
from .class_bank import BankEntry, ClassBank, SupportCrops
from .config import AirDetConfig, load_config
from .defaults import MAX_SHOTS, SCORE_THRESHOLD
from .images import ImageLike, load_image, support_tensors
from .model.airdet import AirDet
from .model.transform import to_unit_float
from .runtime.engine import ENGINES, Engine, open_engine
from .structures import ClassPrototypes, Detections, check_box, check_score_threshold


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
        self.device = torch.device(device)
        self.model = model.eval().to(self.device)
        self.config = config
        self.fingerprint = model_fingerprint(self.model)
        self.model_name = config.name  # named in class-bank files and in the errors about them
        self._bank = ClassBank()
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
        self._engine = open_engine(engine, self.model, onnx_dir)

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
        self._bank.check_new(name, replace)
        crops, crop_boxes = self._support_shots(name, images, boxes)
        prototype, _ = self._encode(crops, crop_boxes)
        supports = SupportCrops(crops.permute(0, 2, 3, 1).numpy(), crop_boxes.numpy())
        self._bank.add(name, prototype, shots=len(crops), replace=replace, supports=supports)

    @torch.no_grad()
    def add_shots(self, name: str, images: Sequence[ImageLike] | ImageLike, boxes: Sequence[Sequence[float]],
                  max_shots: int = MAX_SHOTS) -> int:
        """Append shots to a registered class and re-encode its prototype over all of them: GLR aggregates every
        shot, so the prototype is the one ``add_class`` gives for the old and new shots together (exactly while
        the class is in memory; a class loaded from a bank file is re-encoded from its stored crops, which the file
        keeps as JPEG).

        When the class would hold more than ``max_shots``, earlier shots are dropped, the one most like the
        others first (the highest mean cosine similarity of its res4 RPN kernel to the other kept shots'): a
        near-duplicate view adds least to the prototype. The new shots are always kept.

        Args:
            name: a registered class.
            images, boxes: as ``add_class`` (one box per image).
            max_shots: the most shots the class keeps (>= the number of new shots).

        Returns:
            The class's shot count afterwards.

        Raises:
            KeyError: no class of that name.
            ValueError: bad images or boxes (as ``add_class``), more new shots than ``max_shots``, or a class
                loaded from a bank that stored no support crops (re-register it). The class is then unchanged.
        """
        entry = next((e for e in self._bank.entries() if e.name == name), None)
        if entry is None:
            raise KeyError(f"no class named {name!r}; registered: {self.classes}")
        if entry.supports is None:
            raise ValueError(f"class {name!r} came from a bank that stored no support crops, so its shots cannot "
                             "be re-encoded with new ones; register it again with add_class(..., replace=True)")
        new_crops, new_boxes = self._support_shots(name, images, boxes)
        if len(new_crops) > max_shots:
            raise ValueError(f"class {name!r}: {len(new_crops)} new shots but max_shots is {max_shots}")
        old_crops = torch.from_numpy(entry.supports.crops).permute(0, 3, 1, 2)
        crops = torch.cat([old_crops, new_crops])
        crop_boxes = torch.cat([torch.from_numpy(entry.supports.boxes), new_boxes])
        prototype, kernels = self._encode(crops, crop_boxes)
        keep = torch.arange(len(crops))
        if len(crops) > max_shots:
            keep = shots_to_keep(kernels, len(old_crops), max_shots)
            crops, crop_boxes = crops[keep], crop_boxes[keep]
            prototype, _ = self._encode(crops, crop_boxes)
        supports = SupportCrops(crops.permute(0, 2, 3, 1).contiguous().numpy(), crop_boxes.numpy())
        self._bank.add(name, prototype, shots=len(keep), replace=True, supports=supports)
        return len(keep)

    def _support_shots(self, name: str, images: Sequence[ImageLike] | ImageLike, boxes: Sequence[Sequence[float]]
                       ) -> tuple[Tensor, Tensor]:
        """Validated shots -> their support crops [K, 3, S, S] uint8 and boxes in crop pixels [K, 4]."""
        if isinstance(images, (str, Path, np.ndarray)) or hasattr(images, "convert"):
            images = [images]
            if len(boxes) == 4 and all(isinstance(v, (int, float, np.number)) for v in boxes):
                boxes = [boxes]
        for what, value in (("images", images), ("boxes", boxes)):
            if value is None or isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
                raise ValueError(f"class {name!r}: {what} must be a list (one per support), got "
                                 f"{type(value).__name__}")
        images, boxes = list(images), list(boxes)
        if not images:
            raise ValueError(f"class {name!r}: the support list is empty; give at least one image and box")
        if len(images) != len(boxes):
            raise ValueError(f"class {name!r}: {len(images)} images but {len(boxes)} boxes (one box per image)")
        size, context = self.config.model.input.support_size, self.config.model.input.support_context
        shots = []
        for i, (img, box) in enumerate(zip(images, boxes)):
            arr = load_image(img, what=f"class {name!r} support {i}")
            shots.append((arr, check_box(box, arr.shape[0], arr.shape[1], f"class {name!r} support {i}")))
        return support_tensors(shots, size, context)

    def _encode(self, crops: Tensor, crop_boxes: Tensor) -> tuple[ClassPrototypes, Tensor]:
        """Support crops [K, 3, S, S] uint8 and boxes [K, 4] -> (the class's prototype, each shot's res4 RPN kernel
        [K, C4]). An engine may run the support backbone itself (the same network, faster)."""
        m = self.model
        x = to_unit_float(crops[None], self.device)
        b = crop_boxes[None].to(self.device)
        feats = (self._engine.support_backbone or m.backbone)(m.transform.normalize(x.flatten(0, 1)))
        kernels = m.support_kernels(feats, b)
        return m.encode_support_features(kernels, feats["res4"], b).detach(), kernels["res4"][0]

    def class_entries(self) -> list[BankEntry]:
        """A consistent copy of the registered classes: name, prototype, shots and support crops of each."""
        return self._bank.entries()

    def replace_classes(self, entries: list[BankEntry]) -> None:
        """Make ``entries`` (e.g. an earlier ``class_entries()``) the registered classes, in their order."""
        self._bank.replace_all(list(entries))

    def class_supports(self, name: str) -> SupportCrops | None:
        """The support crops class ``name`` was encoded from ([K, S, S, 3] uint8 and [K, 4] boxes in crop pixels),
        or None for a class loaded from an older bank file that stored none. Raises KeyError for an unknown name.
        """
        for e in self._bank.entries():
            if e.name == name:
                return e.supports
        raise KeyError(f"no class named {name!r}; registered: {self.classes}")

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

    def remove_class(self, name: str) -> None:
        """Unregister a class. Raises KeyError if there is none of that name."""
        self._bank.remove(name)

    def save_classes(self, path: str | Path) -> None:
        """Write the class bank (safetensors, atomically), tagged with this model's fingerprint."""
        self._bank.save(path, self.fingerprint, self.model_name)

    def load_classes(self, path: str | Path, merge: bool = False) -> None:
        """Load a class bank saved by this model: replaces the registered classes (or adds to them with ``merge``).

        Raises:
            ClassBankError: a corrupt file or one made by a different model (the bank is then unchanged).
        """
        fingerprint = self.fingerprint
        try:
            theirs = ClassBank.read_metadata(path).get("model_fingerprint")
        except (OSError, ValueError):
            theirs = None  # ClassBank.read below names the problem
        if theirs not in (None, fingerprint) and theirs == model_fingerprint(self.model, legacy=True):
            fingerprint = theirs  # a bank written before the fingerprint summed in float64
        entries = ClassBank.read(path, fingerprint, self.device, self.model_name, layout=self.prototype_layout())
        if merge:
            for e in entries:
                self._bank.add(e.name, e.prototype, e.shots, replace=True, supports=e.supports)
        else:
            self._bank.replace_all(entries)

    def detect(self, image: ImageLike, score_threshold: float = SCORE_THRESHOLD) -> Detections:
        """Detect every registered class in one image.

        Args:
            image: path, PIL image or HWC array (converted like supports).
            score_threshold: keep detections scoring at least this, in [0, 1] (0 keeps every detection the
                model makes, up to ``model.head.detections_per_image``).

        Returns:
            Detections with boxes XYXY in the image's pixels, sorted by score.
        """
        return self.detect_batch([image], score_threshold)[0]

    def detect_batch(self, images: Sequence[ImageLike], score_threshold: float = SCORE_THRESHOLD) -> list[Detections]:
        """``detect`` for several images at once (an empty list gives an empty list)."""
        if images is None or isinstance(images, (str, bytes)) or not isinstance(images, Sequence):
            raise ValueError(f"images: expected a list of images, got {type(images).__name__}")
        tensors = [torch.from_numpy(load_image(im, what=f"query image {i}")).permute(2, 0, 1)
                   for i, im in enumerate(images)]
        return self.detect_torch([to_unit_float(t, self.device) for t in tensors], score_threshold)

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
        names, prototypes = self._bank.snapshot()
        if prototypes is None:
            raise RuntimeError("no class registered: call add_class(name, images, boxes) or load_classes(path) first")
        if not images:
            return []
        images = [im.to(self.device) for im in images]
        results = self._engine.detect(images, prototypes, score_threshold=float(score_threshold))
        return [Detections(d["boxes"].cpu().numpy().astype(np.float32), d["scores"].cpu().numpy().astype(np.float32),
                           d["labels"].cpu().numpy().astype(np.int64), list(names)) for d in results]


def shots_to_keep(kernels: Tensor, num_old: int, max_shots: int) -> Tensor:
    """Which of K shots a class keeps (``Detector.add_shots``' rule): kernels [K, C] of the old shots then the new
    ones -> sorted indices [max_shots]. Every new shot is kept; old shots are dropped one at a time, each time the
    one whose mean cosine similarity to the other kept shots is highest."""
    unit = torch.nn.functional.normalize(kernels.float(), dim=1)
    sim = unit @ unit.T
    keep = list(range(len(kernels)))
    while len(keep) > max_shots:
        sub = sim[keep][:, keep]
        mean_other = (sub.sum(1) - sub.diagonal()) / max(len(keep) - 1, 1)
        old = [i for i, k in enumerate(keep) if k < num_old]
        drop = max(old, key=lambda i: float(mean_other[i]))
        keep.pop(drop)
    return torch.tensor(keep)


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
