"""The registry of class prototypes: thread-safe changes, and a safetensors file format (never pickle).

A bank file holds, per class, the prototype the detector uses and (since the robot I/O release) the support crops it was
encoded from, JPEG-coded, so that an operator can look at what the model was given (``airdet classes show``).
"""
from __future__ import annotations

import hashlib
import io
import json
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from safetensors import SafetensorError, safe_open
from safetensors.numpy import load as load_safetensors
from safetensors.numpy import save as save_safetensors

from .defaults import NEGATIVE_MAX_OFFSET
from .images import atomic_write_bytes
from .structures import ClassPrototypes, check_class_name

FORMAT = "airdet-classes/2"  # 2: negatives; files of format 1 (no negatives) load as they are
READABLE_FORMATS = ("airdet-classes/1", FORMAT)
# How a bank's negative offsets were set: as ClassRegistry.negative_offset rules (the made-up part stored). Banks
# without the tag stored the raw shortfall, which detection capped at NEGATIVE_MAX_OFFSET: they are capped on load,
# so they detect as they did.
OFFSETS_RULE = "saturation"
SHARED = "shared"  # the tensor-name key of the negatives that guard every class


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
class Negatives:
    """Regions that look like a class but are not (``ClassRegistry.add_negatives``): each encoded alone, as a
    one-shot prototype, and kept with its crop so that an operator can see what was marked.

    Attributes:
        prototypes: M one-shot encodings (ClassPrototypes with M rows).
        crops: the M crops and boxes they were encoded from.
        offsets: [M] float64 >= 0, how far (in logits) each negative fell short of its class on the region it was
            marked on, as much as is made up (``negative_offset``; ``suppress_by_negatives`` adds it, so a negative
            beats its class there); None: zeros.
    """

    prototypes: ClassPrototypes
    crops: SupportCrops
    offsets: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.prototypes)

    def gaps(self) -> np.ndarray:
        """The [M] offsets (zeros where none were measured)."""
        return np.zeros(len(self)) if self.offsets is None else np.asarray(self.offsets, np.float64)

    def keep_last(self, m: int) -> Negatives:
        """The newest ``m`` negatives (a full set drops its oldest first)."""
        idx = list(range(max(len(self) - m, 0), len(self)))
        return Negatives(self.prototypes.index(idx), SupportCrops(self.crops.crops[idx], self.crops.boxes[idx]),
                         self.gaps()[idx])

    @staticmethod
    def cat(parts: list[Negatives]) -> Negatives:
        return Negatives(ClassPrototypes.cat([n.prototypes for n in parts]),
                         SupportCrops(np.concatenate([n.crops.crops for n in parts]),
                                      np.concatenate([np.asarray(n.crops.boxes, np.float32) for n in parts])),
                         np.concatenate([n.gaps() for n in parts]))


@dataclass
class BankEntry:
    """One class of a bank: its prototype (or a baseline's encoding), shot count, optional support crops, and the
    negatives that guard it."""

    name: str
    prototype: Any
    shots: int
    supports: SupportCrops | None = None
    negatives: Negatives | None = None
    calibration: float | None = None  # the class's logit shift (ClassRegistry.calibrate); None: not calibrated


@dataclass
class DetectionSet:
    """What a detection run feeds the engine: the classes' prototypes, and every negative as a pseudo-class run
    apart (so that the negatives never take the classes' proposals or their places among an image's detections).

    Attributes:
        names: the N class names (labels 0..N-1).
        prototypes: the N classes.
        negatives: the M negatives (None: none), labelled N..N+M-1 once their run is merged.
        guards: [M] int64, the class each negative guards (-1: every class).
        calibration: [N] float64, each class's logit shift (0 where not calibrated).
        offsets: [M] float64, each negative's offset (``Negatives.offsets``).
    """

    names: list[str]
    prototypes: ClassPrototypes
    negatives: ClassPrototypes | None
    guards: np.ndarray
    calibration: np.ndarray
    offsets: np.ndarray = field(default_factory=lambda: np.zeros(0))


def as_array(t: Any) -> np.ndarray:
    """A torch tensor or array -> a C-contiguous numpy array (bank files are written and read as numpy, so the
    torch-free runtime reads and writes the same files)."""
    if hasattr(t, "detach"):
        t = t.detach().cpu().numpy()
    return np.ascontiguousarray(t)


def content_sha256(tensors: dict[str, Any]) -> str:
    """SHA-256 over every tensor's name, dtype, shape and bytes, in name order: what a bank file's header records,
    so a changed byte anywhere in the tensors (not only a malformed file) is caught on load. The dtype is spelled
    as torch spells it ("torch.float32"), as in the files written before the runtime read them with numpy."""
    h = hashlib.sha256()
    for k in sorted(tensors):
        t = as_array(tensors[k])
        h.update(f"{k}:torch.{t.dtype}:{tuple(t.shape)}:".encode())
        h.update(t.view(np.uint8).tobytes() if t.size else b"")
    return h.hexdigest()


def _encode_jpeg(crop: np.ndarray) -> np.ndarray:
    buf = io.BytesIO()
    Image.fromarray(crop).save(buf, format="JPEG", quality=95)
    return np.frombuffer(buf.getvalue(), dtype=np.uint8)


def _decode_jpeg(data: np.ndarray) -> np.ndarray:
    with Image.open(io.BytesIO(data.tobytes())) as img:
        return np.asarray(img.convert("RGB"))


def shots_to_keep(kernels: Any, num_old: int, max_shots: int) -> np.ndarray:
    """Which of K shots a class keeps when it would exceed ``max_shots`` (``add_shots``' rule): kernels [K, C] (each
    shot's res4 RPN kernel) of the old shots then the new ones -> sorted indices [max_shots]. Every new shot is
    kept; old shots are dropped one at a time, each time the one whose mean cosine similarity to the other kept
    shots is highest (a near-duplicate view adds least to the prototype)."""
    k = as_array(kernels).astype(np.float64)
    unit = k / np.maximum(np.linalg.norm(k, axis=1, keepdims=True), 1e-12)
    sim = unit @ unit.T
    keep = list(range(len(k)))
    while len(keep) > max_shots:
        sub = sim[np.ix_(keep, keep)]
        mean_other = (sub.sum(1) - sub.diagonal()) / max(len(keep) - 1, 1)
        old = [i for i, j in enumerate(keep) if j < num_old]
        keep.pop(max(old, key=lambda i: float(mean_other[i])))
    return np.asarray(keep, dtype=np.int64)


class ClassBank:
    """Named classes, in registration order. All changes take a lock; reads get consistent snapshots.

    Each class holds an encoding of its supports: a ClassPrototypes for the Detector (which ``snapshot``, ``save``
    and ``read`` need), or whatever a classical baseline keeps (``items`` serves those).
    """

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._items: dict[str, BankEntry] = {}
        self._shared: Negatives | None = None
        self._snapshot: tuple[list[str], ClassPrototypes | None] | None = None
        self._detection_set: DetectionSet | None = None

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
            supports: SupportCrops | None = None, negatives: Negatives | None = None,
            calibration: float | None = None) -> None:
        with self._lock:
            self.check_new(name, replace)
            self._items[name] = BankEntry(name, prototype, shots, supports, negatives, calibration)
            self._changed()

    def set_calibration(self, name: str, calibration: float | None) -> None:
        with self._lock:
            e = self._items[name]
            self._items[name] = BankEntry(e.name, e.prototype, e.shots, e.supports, e.negatives, calibration)
            self._changed()

    def _changed(self) -> None:
        self._snapshot = None
        self._detection_set = None

    @property
    def shared_negatives(self) -> Negatives | None:
        """The negatives that guard every class (None: none)."""
        return self._shared

    def set_negatives(self, name: str | None, negatives: Negatives | None) -> None:
        """Replace the negatives of class ``name`` (None: the shared ones that guard every class)."""
        with self._lock:
            if name is None:
                self._shared = negatives
            else:
                if name not in self._items:
                    raise KeyError(f"no class named {name!r}; registered: {list(self._items)}")
                e = self._items[name]
                self._items[name] = BankEntry(e.name, e.prototype, e.shots, e.supports, negatives, e.calibration)
            self._changed()

    def detection_set(self) -> DetectionSet | None:
        """The classes and every negative stacked for one engine run (None: no class), cached until a change."""
        with self._lock:
            if self._detection_set is None:
                names, stacked = self.snapshot()
                if stacked is None:
                    return None
                parts, guards, offsets = [], [], []
                for i, e in enumerate(self._items.values()):
                    if e.negatives is not None and len(e.negatives):
                        parts.append(e.negatives.prototypes)
                        guards += [i] * len(e.negatives)
                        offsets.append(e.negatives.gaps())
                if self._shared is not None and len(self._shared):
                    parts.append(self._shared.prototypes)
                    guards += [-1] * len(self._shared)
                    offsets.append(self._shared.gaps())
                calibration = np.asarray([e.calibration or 0.0 for e in self._items.values()], np.float64)
                self._detection_set = DetectionSet(list(names), stacked, ClassPrototypes.cat(parts) if parts else None,
                                                   np.asarray(guards, dtype=np.int64), calibration,
                                                   np.concatenate(offsets) if offsets else np.zeros(0))
            return self._detection_set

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
            self._changed()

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
            shared = self._shared
        if stacked is None:
            raise ValueError("no classes registered: nothing to save")
        tensors = {f"kernel.{k}": as_array(v) for k, v in stacked.rpn_kernels.items()}
        tensors["roi"] = as_array(stacked.roi)
        for i, e in enumerate(entries):
            if e.supports is not None:
                for k, crop in enumerate(e.supports.crops):
                    tensors[f"support.{i}.{k}"] = _encode_jpeg(crop)
                tensors[f"support_boxes.{i}"] = np.ascontiguousarray(e.supports.boxes, np.float32)
        for key, neg in [*((str(i), e.negatives) for i, e in enumerate(entries)), (SHARED, shared)]:
            if neg is not None and len(neg):
                tensors.update({f"negative.{key}.kernel.{k}": as_array(v)
                                for k, v in neg.prototypes.rpn_kernels.items()})
                tensors[f"negative.{key}.roi"] = as_array(neg.prototypes.roi)
                tensors[f"negative_boxes.{key}"] = np.ascontiguousarray(neg.crops.boxes, np.float32)
                tensors[f"negative_offsets.{key}"] = np.ascontiguousarray(neg.gaps(), np.float32)
                for j, crop in enumerate(neg.crops.crops):
                    tensors[f"negative_crop.{key}.{j}"] = _encode_jpeg(crop)
        counts = [len(e.negatives) if e.negatives is not None else 0 for e in entries]
        meta = {"format": FORMAT, "model_fingerprint": fingerprint, "model_name": model_name,
                "names": json.dumps(names), "shots": json.dumps([e.shots for e in entries]),
                "negatives": json.dumps(counts), "shared_negatives": str(len(shared) if shared is not None else 0),
                "calibration": json.dumps([e.calibration for e in entries]), "negative_offsets": OFFSETS_RULE,
                "content_sha256": content_sha256(tensors)}
        atomic_write_bytes(path, save_safetensors(tensors, metadata=meta))

    @staticmethod
    def read_metadata(path: str | Path) -> dict[str, Any]:
        """The header of a bank file: format, model fingerprint and name, class names and shots (no tensors)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no class-bank file at {path}")
        try:
            with safe_open(str(path), framework="numpy") as f:
                meta = f.metadata() or {}
        except (SafetensorError, ValueError, OSError) as e:
            raise ClassBankError(f"{path} is not a readable class-bank file ({e})") from e
        if meta.get("format") not in READABLE_FORMATS:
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
        try:  # format 1 has no negatives
            negatives = json.loads(meta.get("negatives", json.dumps([0] * len(names))))
            shared = int(meta.get("shared_negatives", "0"))
        except ValueError as e:
            raise ClassBankError(f"{path}: the negative counts in its header are not numbers ({e})") from e
        if (not isinstance(negatives, list) or len(negatives) != len(names) or shared < 0
                or not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in negatives)):
            raise ClassBankError(f"{path}: need one negative count >= 0 per class ({len(names)} classes), got "
                                 f"{negatives!r} (shared {shared})")
        try:
            calibration = json.loads(meta.get("calibration", json.dumps([None] * len(names))))
        except ValueError as e:
            raise ClassBankError(f"{path}: the calibration in its header is not JSON ({e})") from e
        if not isinstance(calibration, list) or len(calibration) != len(names) or not all(
                c is None or (isinstance(c, (int, float)) and not isinstance(c, bool) and np.isfinite(c))
                for c in calibration):
            raise ClassBankError(f"{path}: need one finite calibration (or null) per class, got {calibration!r}")
        return {"format": meta["format"], "model_fingerprint": meta.get("model_fingerprint", ""),
                "model_name": meta.get("model_name", ""), "names": names, "shots": shots,
                "negatives": negatives, "shared_negatives": shared, "calibration": calibration,
                "negative_offsets": meta.get("negative_offsets"), "content_sha256": meta.get("content_sha256")}

    @staticmethod
    def read(path: str | Path, fingerprint: str, device: Any = None, model_name: str = "",
             layout: dict[str, tuple[int, ...]] | None = None) -> list[BankEntry]:
        """The classes of a bank file (``read_bank`` without the shared negatives)."""
        return ClassBank.read_bank(path, fingerprint, device, model_name, layout)[0]

    @staticmethod
    def read_bank(path: str | Path, fingerprint: str, device: Any = None, model_name: str = "",
                  layout: dict[str, tuple[int, ...]] | None = None) -> tuple[list[BankEntry], Negatives | None]:
        """Read a class-bank file, refusing one made by a different model or whose contents disagree: (its classes,
        the negatives that guard every class or None).

        Everything is checked before anything is returned: the header (names: distinct non-empty strings, one per
        prototype row; one positive shot count per class; the model's fingerprint), every tensor's name, kind and
        shape (``layout``: tensor name -> the shape of one class's row, from the model), no missing or extra
        tensor, finite values, the stored support crops (K JPEGs and a [K, 4] box array per class), and each set of
        negatives (one row per negative in every prototype tensor, of the classes' layout, with its crops).
        The prototypes come as numpy arrays with ``device`` None, else as torch tensors on it. Files of format 1
        (before negatives) load as they are.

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
            if t is None or not np.issubdtype(t.dtype, np.floating) or t.ndim < 2 or t.shape[0] != n:
                what = "missing" if t is None else f"{t.dtype} of shape {tuple(t.shape)}"
                raise ClassBankError(f"{path}: tensor {key!r} should be floats with one row per class ({n}), got "
                                     f"{what}")
            if not np.isfinite(t).all():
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
        counts = {**{str(i): c for i, c in enumerate(meta["negatives"])}, SHARED: meta["shared_negatives"]}
        negatives: dict[str, Negatives] = {}
        for key, m in counts.items():
            if not m:
                continue
            names_of = {"roi": f"negative.{key}.roi", **{f"kernel.{k}": f"negative.{key}.kernel.{k}" for k in kernels}}
            rows = {}
            for what, tname in names_of.items():
                t = tensors.get(tname)
                want = (m, *(roi.shape[1:] if what == "roi" else kernels[what.split(".", 1)[1]].shape[1:]))
                if t is None or not np.issubdtype(t.dtype, np.floating) or tuple(t.shape) != want \
                        or not np.isfinite(t).all():
                    got = "missing" if t is None else f"{t.dtype} {tuple(t.shape)}"
                    raise ClassBankError(f"{path}: tensor {tname!r} should be {want} finite floats (its header "
                                         f"counts {m} negatives), got {got}")
                rows[what] = t
            boxes = tensors.get(f"negative_boxes.{key}")
            try:
                if boxes is None or boxes.shape != (m, 4) or not np.isfinite(boxes).all():
                    raise ValueError(f"negative_boxes.{key} should be {m}x4 finite floats")
                crops = np.stack([_decode_jpeg(tensors[f"negative_crop.{key}.{j}"]) for j in range(m)])
                offsets = tensors.get(f"negative_offsets.{key}")  # absent in banks written before offsets
                if offsets is not None and (offsets.shape != (m,) or not np.isfinite(offsets).all()
                                            or (offsets < 0).any()):
                    raise ValueError(f"negative_offsets.{key} should be {m} finite floats >= 0")
            except (KeyError, OSError, ValueError, TypeError, RuntimeError, AttributeError) as e:
                raise ClassBankError(f"{path}: the negative crops of {key} are damaged ({e})") from e
            protos = ClassPrototypes({k.split(".", 1)[1]: v for k, v in rows.items() if k != "roi"}, rows["roi"])
            if offsets is not None:
                offsets = offsets.astype(np.float64)
                if meta["negative_offsets"] != OFFSETS_RULE:  # the raw shortfall: what detection made of it then
                    offsets = np.minimum(offsets, NEGATIVE_MAX_OFFSET)
            negatives[key] = Negatives(protos.torch(device) if device is not None else protos,
                                       SupportCrops(crops, boxes), offsets)
            allowed |= {*names_of.values(), f"negative_boxes.{key}", f"negative_offsets.{key}",
                        *(f"negative_crop.{key}.{j}" for j in range(m))}
        extra = sorted(set(tensors) - allowed)
        if extra:
            raise ClassBankError(f"{path}: unexpected tensors {extra[:5]} (a bank holds kernel.*, roi, the support "
                                 "crops of its classes and their negatives)")
        stacked = ClassPrototypes(kernels, roi)
        if device is not None:
            stacked = stacked.torch(device)
        entries = []
        for i, (name, k) in enumerate(zip(names, shots)):
            supports = None
            if f"support_boxes.{i}" in tensors:
                boxes = tensors[f"support_boxes.{i}"]
                try:
                    if (boxes.shape != (k, 4) or not np.issubdtype(boxes.dtype, np.floating)
                            or not np.isfinite(boxes).all()):
                        raise ValueError(f"support_boxes.{i} should be {k}x4 finite floats, got {boxes.dtype} "
                                         f"{tuple(boxes.shape)}")
                    crops = np.stack([_decode_jpeg(tensors[f"support.{i}.{j}"]) for j in range(k)])
                except (KeyError, OSError, ValueError, TypeError, RuntimeError) as e:
                    raise ClassBankError(f"{path}: the support crops of class {name!r} are damaged ({e})") from e
                supports = SupportCrops(crops, boxes)
            entries.append(BankEntry(name, stacked.index([i]), k, supports, negatives.get(str(i)),
                                     meta["calibration"][i]))
        return entries, negatives.get(SHARED)

    def replace_all(self, entries: list[BankEntry], shared: Negatives | None | str = "keep") -> None:
        """Make ``entries`` the classes (and ``shared`` the shared negatives, unless "keep")."""
        with self._lock:
            self._items = {e.name: e for e in entries}
            if not isinstance(shared, str):
                self._shared = shared
            self._changed()
