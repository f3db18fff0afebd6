"""The registry of class prototypes: thread-safe changes, and a safetensors file format (never pickle)."""
from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from .io import atomic_write_bytes
from .structures import ClassPrototypes

FORMAT = "airdet-classes/1"


class ClassBankError(ValueError):
    """A class-bank file that is corrupt or was made by another model."""


class ClassBank:
    """Named classes, in registration order. All changes take a lock; reads get consistent snapshots.

    Each class holds an encoding of its supports: a ClassPrototypes for the Detector (which ``snapshot``, ``save``
    and ``read`` need), or whatever a classical baseline keeps (``items`` serves those).
    """

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._items: dict[str, tuple[Any, int]] = {}  # name -> (prototype or encoding, number of shots)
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
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"class name must be a non-empty string, got {name!r}")
        if not replace and name in self._items:
            raise ValueError(f"class {name!r} is already registered; pass replace=True to replace it")

    def add(self, name: str, prototype: Any, shots: int, replace: bool = False) -> None:
        with self._lock:
            self.check_new(name, replace)
            self._items[name] = (prototype, shots)
            self._snapshot = None

    def items(self) -> list[tuple[str, Any, int]]:
        """A consistent copy of (name, prototype or encoding, shots), in registration order."""
        with self._lock:
            return [(n, p, s) for n, (p, s) in self._items.items()]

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
                stacked = ClassPrototypes.cat([p for p, _ in self._items.values()]) if names else None
                self._snapshot = (names, stacked)
            return self._snapshot

    def save(self, path: str | Path, fingerprint: str) -> None:
        """Write all classes atomically, tagged with the fingerprint of the model that encoded them."""
        with self._lock:
            names, stacked = self.snapshot()
            shots = [self._items[n][1] for n in names]
        if stacked is None:
            raise ValueError("no classes registered: nothing to save")
        tensors = {f"kernel.{k}": v.detach().cpu().contiguous() for k, v in stacked.rpn_kernels.items()}
        tensors["roi"] = stacked.roi.detach().cpu().contiguous()
        meta = {"format": FORMAT, "model_fingerprint": fingerprint, "names": json.dumps(names),
                "shots": json.dumps(shots)}
        atomic_write_bytes(path, save_safetensors(tensors, metadata=meta))

    @staticmethod
    def read(path: str | Path, fingerprint: str, device: torch.device | str = "cpu"
             ) -> list[tuple[str, ClassPrototypes, int]]:
        """Read a class-bank file, refusing one made by a different model. Returns (name, prototype, shots)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no class-bank file at {path}")
        try:
            with safe_open(str(path), framework="pt") as f:
                meta = f.metadata() or {}
            tensors = load_safetensors(path.read_bytes())
        except (SafetensorError, ValueError, OSError) as e:
            raise ClassBankError(f"{path} is not a readable class-bank file ({e})") from e
        if meta.get("format") != FORMAT:
            raise ClassBankError(f"{path} is not an airdet class bank (format {meta.get('format')!r})")
        if meta.get("model_fingerprint") != fingerprint:
            raise ClassBankError(
                f"{path} was made by a different model (fingerprint {meta.get('model_fingerprint')}, this model "
                f"{fingerprint}); register the classes again with this model")
        names, shots = json.loads(meta["names"]), json.loads(meta["shots"])
        kernels = {k.split(".", 1)[1]: v.to(device) for k, v in tensors.items() if k.startswith("kernel.")}
        stacked = ClassPrototypes(kernels, tensors["roi"].to(device))
        return [(n, stacked.index([i]), s) for i, (n, s) in enumerate(zip(names, shots))]

    def replace_all(self, items: list[tuple[str, ClassPrototypes, int]]) -> None:
        with self._lock:
            self._items = {n: (p, s) for n, p, s in items}
            self._snapshot = None
