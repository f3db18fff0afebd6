"""The registry of class prototypes: thread-safe changes, and a safetensors file format (never pickle).

A bank file holds, per class, the prototype the detector uses and (since the robot I/O release) the support crops it was
encoded from, JPEG-coded, so that an operator can look at what the model was given (``airdet classes show``).
"""
from __future__ import annotations

import hashlib
import io
import json
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image
from safetensors import SafetensorError, safe_open
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from .images import atomic_write_bytes
from .structures import ClassPrototypes, check_class_name

FORMAT = "airdet-classes/1"


class ClassBankError(ValueError):
    """A class-bank file that is corrupt or was made by another model."""


@dataclass
class SupportCrops:
    """The support crops a class was encoded from: what the model was given.

    Attributes:
        crops: [K, S, S, 3] uint8 RGB square crops (context margin and zero padding included).
        boxes: [K, 4] float32 XYXY boxes in crop pixels.
    """

    crops: np.ndarray
    boxes: np.ndarray


@dataclass
class BankEntry:
    """One class of a bank: its prototype (or a baseline's encoding), shot count and optional support crops."""

    name: str
    prototype: Any
    shots: int
    supports: SupportCrops | None = None


def content_sha256(tensors: dict[str, torch.Tensor]) -> str:
    """SHA-256 over every tensor's name, dtype, shape and bytes, in name order: what a bank file's header records,
    so a changed byte anywhere in the tensors (not only a malformed file) is caught on load."""
    h = hashlib.sha256()
    for k in sorted(tensors):
        t = tensors[k].contiguous()
        h.update(f"{k}:{t.dtype}:{tuple(t.shape)}:".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _encode_jpeg(crop: np.ndarray) -> torch.Tensor:
    buf = io.BytesIO()
    Image.fromarray(crop).save(buf, format="JPEG", quality=95)
    return torch.frombuffer(bytearray(buf.getvalue()), dtype=torch.uint8)


def _decode_jpeg(data: torch.Tensor) -> np.ndarray:
    with Image.open(io.BytesIO(data.numpy().tobytes())) as img:
        return np.asarray(img.convert("RGB"))


class ClassBank:
    """Named classes, in registration order. All changes take a lock; reads get consistent snapshots.

    Each class holds an encoding of its supports: a ClassPrototypes for the Detector (which ``snapshot``, ``save``
    and ``read`` need), or whatever a classical baseline keeps (``items`` serves those).
    """

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._items: dict[str, BankEntry] = {}
        self._snapshot: tuple[list[str], ClassPrototypes | None] | None = None

    @property
    def names(self) -> list[str]:
        with self._lock:
            return list(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, name: str) -> bool:
        return name in self._items

    def check_new(self, name: str, replace: bool = False) -> None:
        """Raise ValueError unless ``name`` is a valid class name that may be added (call before encoding)."""
        check_class_name(name)
        if not replace and name in self._items:
            raise ValueError(f"class {name!r} is already registered; pass replace=True to replace it")

    def add(self, name: str, prototype: Any, shots: int, replace: bool = False,
            supports: SupportCrops | None = None) -> None:
        with self._lock:
            self.check_new(name, replace)
            self._items[name] = BankEntry(name, prototype, shots, supports)
            self._snapshot = None

    def items(self) -> list[tuple[str, Any, int]]:
        """A consistent copy of (name, prototype or encoding, shots), in registration order."""
        with self._lock:
            return [(e.name, e.prototype, e.shots) for e in self._items.values()]

    def entries(self) -> list[BankEntry]:
        """A consistent copy of every entry, in registration order."""
        with self._lock:
            return list(self._items.values())

    def remove(self, name: str) -> None:
        with self._lock:
            if name not in self._items:
                raise KeyError(f"no class named {name!r}; registered: {list(self._items)}")
            del self._items[name]
            self._snapshot = None

    def snapshot(self) -> tuple[list[str], ClassPrototypes | None]:
        """(names, prototypes stacked over classes), cached until the next change."""
        with self._lock:
            if self._snapshot is None:
                names = list(self._items)
                stacked = ClassPrototypes.cat([e.prototype for e in self._items.values()]) if names else None
                self._snapshot = (names, stacked)
            return self._snapshot

    def save(self, path: str | Path, fingerprint: str, model_name: str = "") -> None:
        """Write all classes atomically, tagged with the fingerprint (and name) of the model that encoded them."""
        with self._lock:
            names, stacked = self.snapshot()
            entries = [self._items[n] for n in names]
        if stacked is None:
            raise ValueError("no classes registered: nothing to save")
        tensors = {f"kernel.{k}": v.detach().cpu().contiguous() for k, v in stacked.rpn_kernels.items()}
        tensors["roi"] = stacked.roi.detach().cpu().contiguous()
        for i, e in enumerate(entries):
            if e.supports is not None:
                for k, crop in enumerate(e.supports.crops):
                    tensors[f"support.{i}.{k}"] = _encode_jpeg(crop)
                tensors[f"support_boxes.{i}"] = torch.from_numpy(np.asarray(e.supports.boxes, np.float32))
        meta = {"format": FORMAT, "model_fingerprint": fingerprint, "model_name": model_name,
                "names": json.dumps(names), "shots": json.dumps([e.shots for e in entries]),
                "content_sha256": content_sha256(tensors)}
        atomic_write_bytes(path, save_safetensors(tensors, metadata=meta))

    @staticmethod
    def read_metadata(path: str | Path) -> dict[str, Any]:
        """The header of a bank file: format, model fingerprint and name, class names and shots (no tensors)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no class-bank file at {path}")
        try:
            with safe_open(str(path), framework="pt") as f:
                meta = f.metadata() or {}
        except (SafetensorError, ValueError, OSError) as e:
            raise ClassBankError(f"{path} is not a readable class-bank file ({e})") from e
        if meta.get("format") != FORMAT:
            raise ClassBankError(f"{path} is not an airdet class bank (format {meta.get('format')!r})")
        try:
            names, shots = json.loads(meta["names"]), json.loads(meta["shots"])
        except (KeyError, ValueError) as e:
            raise ClassBankError(f"{path}: the class list in its header is missing or not JSON ({e})") from e
        if (not isinstance(names, list) or not all(isinstance(n, str) and n.strip() for n in names)
                or len(set(names)) != len(names)):
            raise ClassBankError(f"{path}: class names must be distinct non-empty strings, got {names!r}")
        if not isinstance(shots, list) or len(shots) != len(names) or not all(
                isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in shots):
            raise ClassBankError(f"{path}: need one positive shot count per class ({len(names)} classes), got "
                                 f"{shots!r}")
        return {"format": meta["format"], "model_fingerprint": meta.get("model_fingerprint", ""),
                "model_name": meta.get("model_name", ""), "names": names, "shots": shots,
                "content_sha256": meta.get("content_sha256")}

    @staticmethod
    def read(path: str | Path, fingerprint: str, device: torch.device | str = "cpu", model_name: str = "",
             layout: dict[str, tuple[int, ...]] | None = None) -> list[BankEntry]:
        """Read a class-bank file, refusing one made by a different model or whose contents disagree.

        Everything is checked before anything is returned: the header (names: distinct non-empty strings, one per
        prototype row; one positive shot count per class; the model's fingerprint), every tensor's name, kind and
        shape (``layout``: tensor name -> the shape of one class's row, from the model), no missing or extra
        tensor, finite values, and the stored support crops (K JPEGs and a [K, 4] box array per class).

        Raises:
            FileNotFoundError: no such file.
            ClassBankError: anything else, naming the field.
        """
        path = Path(path)
        meta = ClassBank.read_metadata(path)
        if meta["model_fingerprint"] != fingerprint:
            theirs = f"{meta['model_name'] or 'unnamed model'} (fingerprint {meta['model_fingerprint']})"
            ours = f"{model_name or 'unnamed model'} (fingerprint {fingerprint})"
            raise ClassBankError(f"{path} was made by a different model: {theirs}; this detector is {ours}. Register "
                                 "the classes again with this model")
        try:
            tensors = load_safetensors(path.read_bytes())
        except (SafetensorError, ValueError, OSError) as e:
            raise ClassBankError(f"{path} is not a readable class-bank file ({e})") from e
        if meta["content_sha256"] is not None and content_sha256(tensors) != meta["content_sha256"]:
            raise ClassBankError(f"{path}: its tensors do not match the SHA-256 in its header (the file was changed "
                                 "or damaged); register the classes again or restore the file")
        names, shots = meta["names"], meta["shots"]
        kernels = {k.split(".", 1)[1]: v for k, v in tensors.items() if k.startswith("kernel.")}
        roi = tensors.get("roi")
        n = len(names)
        for key, t in [("roi", roi), *((f"kernel.{k}", v) for k, v in kernels.items())]:
            if t is None or not t.is_floating_point() or t.dim() < 2 or t.shape[0] != n:
                what = "missing" if t is None else f"{t.dtype} of shape {tuple(t.shape)}"
                raise ClassBankError(f"{path}: tensor {key!r} should be floats with one row per class ({n}), got "
                                     f"{what}")
            if not torch.isfinite(t).all():
                raise ClassBankError(f"{path}: tensor {key!r} holds non-finite values")
        if not kernels:
            raise ClassBankError(f"{path}: no RPN kernels (kernel.*) in the file")
        if layout is not None:
            got = {"roi": tuple(roi.shape[1:]), **{f"kernel.{k}": tuple(v.shape[1:]) for k, v in kernels.items()}}
            if set(got) != set(layout):
                raise ClassBankError(f"{path}: prototype tensors {sorted(got)} do not match this model's "
                                     f"{sorted(layout)}")
            wrong = [k for k in got if got[k] != tuple(layout[k])]
            if wrong:
                raise ClassBankError(f"{path}: tensor {wrong[0]!r} has rows of shape {got[wrong[0]]}, this model's "
                                     f"are {tuple(layout[wrong[0]])}")
        allowed = {"roi", *(f"kernel.{k}" for k in kernels)}
        for i, k in enumerate(shots):
            if f"support_boxes.{i}" in tensors:
                allowed |= {f"support_boxes.{i}", *(f"support.{i}.{j}" for j in range(k))}
        extra = sorted(set(tensors) - allowed)
        if extra:
            raise ClassBankError(f"{path}: unexpected tensors {extra[:5]} (a bank holds kernel.*, roi and the support "
                                 "crops of its classes)")
        stacked = ClassPrototypes({k: v.to(device) for k, v in kernels.items()}, roi.to(device))
        entries = []
        for i, (name, k) in enumerate(zip(names, shots)):
            supports = None
            if f"support_boxes.{i}" in tensors:
                boxes = tensors[f"support_boxes.{i}"]
                try:
                    if boxes.shape != (k, 4) or not boxes.is_floating_point() or not torch.isfinite(boxes).all():
                        raise ValueError(f"support_boxes.{i} should be {k}x4 finite floats, got {boxes.dtype} "
                                         f"{tuple(boxes.shape)}")
                    crops = np.stack([_decode_jpeg(tensors[f"support.{i}.{j}"]) for j in range(k)])
                except (KeyError, OSError, ValueError, TypeError, RuntimeError) as e:
                    raise ClassBankError(f"{path}: the support crops of class {name!r} are damaged ({e})") from e
                supports = SupportCrops(crops, boxes.numpy())
            entries.append(BankEntry(name, stacked.index([i]), k, supports))
        return entries

    def replace_all(self, entries: list[BankEntry]) -> None:
        with self._lock:
            self._items = {e.name: e for e in entries}
            self._snapshot = None
