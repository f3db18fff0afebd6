"""The class-bank file format (format 2, safetensors; never pickle): writing a detector's classes, reading the
header alone, and reading and validating a whole file.

A bank file holds, per class, the prototype the detector uses, the support crops it was encoded from (JPEG-coded,
so that an operator can look at what the model was given: ``airdet classes show``), its negatives and its
calibration, tagged with the fingerprint of the model that encoded them.
"""
from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from safetensors import SafetensorError, safe_open
from safetensors.numpy import load as load_safetensors
from safetensors.numpy import save as save_safetensors

from ..defaults import NEGATIVE_UNTAGGED_OFFSET
from ..images import atomic_write_bytes
from ..structures import ClassPrototypes, check_class_name
from .entries import BankEntry, Negatives, SupportCrops, as_array


FORMAT = "airdet-classes/2"  # 2: negatives; files of format 1 (no negatives) load as they are
READABLE_FORMATS = ("airdet-classes/1", FORMAT)
# How a bank's negative offsets were set: as ClassRegistry.negative_offset rules (the made-up part stored),
# measured on the class's detection box itself ("same-box", since negatives are scored on the detections). Banks
# of "saturation" measured them on the negative's own boxes, with the same rules: loaded as they are. Banks without
# the tag stored the raw shortfall, which detection capped at NEGATIVE_UNTAGGED_OFFSET: they are capped on load.
OFFSETS_RULE = "same-box"
OFFSETS_RULES = (OFFSETS_RULE, "saturation")
SHARED = "shared"  # the tensor-name key of the negatives that guard every class
# What a bank's header may declare, checked before anything is read or allocated from it: a crafted header must not
# hang or kill the process that loads it (the console loads a bank at start, the ROS node too).
MAX_BANK_BYTES = 2**30
MAX_BANK_CLASSES = 10_000
MAX_BANK_SHOTS = 1_000  # per class
MAX_BANK_NEGATIVES = 1_000  # per class, and shared
MAX_CALIBRATION_SHIFT = 50.0  # logits: beyond it a shift silently disables or forces a class
MAX_CROP_SIDE = 4096  # a stored support crop's side, in pixels
CROP_FORMATS = ("JPEG", "PNG")


class ClassBankError(ValueError):
    """A class-bank file that is corrupt or was made by another model."""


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
    with Image.open(io.BytesIO(data.tobytes()), formats=CROP_FORMATS) as img:
        if max(img.size) > MAX_CROP_SIDE:
            raise ValueError(f"a {img.size[0]}x{img.size[1]} crop, over {MAX_CROP_SIDE} px a side")
        return np.asarray(img.convert("RGB"))


def header_sha256(meta: dict[str, str]) -> str:
    """SHA-256 of a bank's header fields (all but this one), in key order: an edited header is caught on load."""
    body = json.dumps({k: meta[k] for k in sorted(meta) if k != "header_sha256"}, sort_keys=True)
    return hashlib.sha256(body.encode()).hexdigest()


def save_bank(path: str | Path, entries: list[BankEntry], shared: Negatives | None, fingerprint: str,
              model_name: str = "") -> None:
    """Write ``entries`` (and the ``shared`` negatives) atomically, tagged with the fingerprint (and name) of the
    model that encoded them."""
    if not entries:
        raise ValueError("no classes registered: nothing to save")
    names = [e.name for e in entries]
    stacked = ClassPrototypes.cat([e.prototype for e in entries])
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
    meta["header_sha256"] = header_sha256(meta)
    atomic_write_bytes(path, save_safetensors(tensors, metadata=meta))


def read_header(path: str | Path) -> dict[str, Any]:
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
    if "header_sha256" in meta and header_sha256(meta) != meta["header_sha256"]:
        raise ClassBankError(f"{path}: its header does not match the SHA-256 recorded with it (the header was "
                             "edited or damaged); register the classes again or restore the file")
    try:
        names, shots = json.loads(meta["names"]), json.loads(meta["shots"])
    except (KeyError, ValueError) as e:
        raise ClassBankError(f"{path}: the class list in its header is missing or not JSON ({e})") from e
    if (not isinstance(names, list) or not all(isinstance(n, str) and n.strip() for n in names)
            or len(set(names)) != len(names)):
        raise ClassBankError(f"{path}: class names must be distinct non-empty strings, got {str(names)[:200]}")
    if len(names) > MAX_BANK_CLASSES:
        raise ClassBankError(f"{path}: {len(names)} classes, over the limit of {MAX_BANK_CLASSES}")
    for name in names:  # the rule every front-end applies to a new class, also to one read from a file
        try:
            check_class_name(name)
        except ValueError as e:
            raise ClassBankError(f"{path}: {e}") from None
    if not isinstance(shots, list) or len(shots) != len(names) or not all(
            isinstance(s, int) and not isinstance(s, bool) and 1 <= s <= MAX_BANK_SHOTS for s in shots):
        raise ClassBankError(f"{path}: need one positive shot count, at most {MAX_BANK_SHOTS}, per class "
                             f"({len(names)} classes), got {str(shots)[:200]}")
    try:  # format 1 has no negatives
        negatives = json.loads(meta.get("negatives", json.dumps([0] * len(names))))
        shared = int(meta.get("shared_negatives", "0"))
    except ValueError as e:
        raise ClassBankError(f"{path}: the negative counts in its header are not numbers ({e})") from e
    if (not isinstance(negatives, list) or len(negatives) != len(names) or not 0 <= shared <= MAX_BANK_NEGATIVES
            or not all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= MAX_BANK_NEGATIVES
                       for c in negatives)):
        raise ClassBankError(f"{path}: need one negative count >= 0, at most {MAX_BANK_NEGATIVES}, per class "
                             f"({len(names)} classes), got {str(negatives)[:200]} (shared {shared})")
    try:
        calibration = json.loads(meta.get("calibration", json.dumps([None] * len(names))))
    except ValueError as e:
        raise ClassBankError(f"{path}: the calibration in its header is not JSON ({e})") from e
    if not isinstance(calibration, list) or len(calibration) != len(names) or not all(
            c is None or (isinstance(c, (int, float)) and not isinstance(c, bool)
                          and abs(c) <= MAX_CALIBRATION_SHIFT) for c in calibration):  # NaN fails the comparison
        raise ClassBankError(f"{path}: need one finite calibration within {MAX_CALIBRATION_SHIFT:g} logits (or "
                             f"null) per class, got {str(calibration)[:200]}")
    rule = meta.get("negative_offsets")
    if rule is not None and rule not in OFFSETS_RULES:  # absent: a bank from before the tag (capped on load)
        raise ClassBankError(f"{path}: negative offsets set by an unknown rule {str(rule)[:80]!r}; this version "
                             f"writes {OFFSETS_RULE!r}")
    model_name = meta.get("model_name", "")
    if model_name:  # printed in messages: the class-name rule keeps escapes and megabytes off the terminal
        try:
            check_class_name(model_name)
        except ValueError as e:
            raise ClassBankError(f"{path}: its model name is not a printable name ({e})") from None
    return {"format": meta["format"], "model_fingerprint": meta.get("model_fingerprint", ""),
            "model_name": meta.get("model_name", ""), "names": names, "shots": shots,
            "negatives": negatives, "shared_negatives": shared, "calibration": calibration,
            "negative_offsets": meta.get("negative_offsets"), "content_sha256": meta.get("content_sha256")}


def read_bank(path: str | Path, fingerprint: str, device: Any = None, model_name: str = "",
              layout: dict[str, tuple[int, ...]] | None = None, verify: bool = True
              ) -> tuple[list[BankEntry], Negatives | None]:
    """Read a class-bank file, refusing one made by a different model or whose contents disagree: (its classes,
    the negatives that guard every class or None).

    Everything is checked before anything is returned: the header (names: distinct non-empty strings, one per
    prototype row; one positive shot count per class; the model's fingerprint), every tensor's name, kind and
    shape (``layout``: tensor name -> the shape of one class's row, from the model), no missing or extra
    tensor, finite values, the stored support crops (K JPEGs and a [K, 4] box array per class), and each set of
    negatives (one row per negative in every prototype tensor, of the classes' layout, with its crops).
    The prototypes come as numpy arrays with ``device`` None, else as torch tensors on it. Files of format 1
    (before negatives) load as they are. A file without the SHA-256 of its tensors is refused unless ``verify`` is
    False (the file is then trusted as it is).

    Raises:
        FileNotFoundError: no such file.
        ClassBankError: anything else, naming the field.
    """
    path = Path(path)
    meta = read_header(path)
    if meta["model_fingerprint"] != fingerprint:
        theirs = f"{meta['model_name'] or 'unnamed model'} (fingerprint {meta['model_fingerprint']})"
        ours = f"{model_name or 'unnamed model'} (fingerprint {fingerprint})"
        raise ClassBankError(f"{path} was made by a different model: {theirs}; this detector is {ours}. Register "
                             "the classes again with this model")
    if path.stat().st_size > MAX_BANK_BYTES:
        raise ClassBankError(f"{path}: {path.stat().st_size} bytes, over the limit of {MAX_BANK_BYTES}")
    try:
        tensors = load_safetensors(path.read_bytes())
    except (SafetensorError, ValueError, OSError) as e:
        raise ClassBankError(f"{path} is not a readable class-bank file ({e})") from e
    if meta["content_sha256"] is None and verify:
        raise ClassBankError(f"{path} records no SHA-256 of its contents, so a change to it cannot be told from the "
                             "bank as written; load it unverified only if you trust the file (verify=False)")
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
        except (KeyError, OSError, ValueError, TypeError, RuntimeError, AttributeError,
                Image.DecompressionBombError) as e:
            raise ClassBankError(f"{path}: the negative crops of {key} are damaged ({e})") from e
        protos = ClassPrototypes({k.split(".", 1)[1]: v for k, v in rows.items() if k != "roi"}, rows["roi"])
        if offsets is not None:
            offsets = offsets.astype(np.float64)
            if meta["negative_offsets"] not in OFFSETS_RULES:  # the raw shortfall: what detection made of it then
                offsets = np.minimum(offsets, NEGATIVE_UNTAGGED_OFFSET)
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
            except (KeyError, OSError, ValueError, TypeError, RuntimeError, Image.DecompressionBombError) as e:
                raise ClassBankError(f"{path}: the support crops of class {name!r} are damaged ({e})") from e
            supports = SupportCrops(crops, boxes)
        entries.append(BankEntry(name, stacked.index([i]), k, supports, negatives.get(str(i)),
                                 meta["calibration"][i]))
    return entries, negatives.get(SHARED)

def bank_entries(bank: str | Path) -> tuple[dict[str, Any], list[BankEntry]]:
    """(header, entries) of a bank file, without a model (its own fingerprint is taken as given)."""
    meta = read_header(bank)
    return meta, read_bank(bank, meta["model_fingerprint"], None, meta["model_name"])[0]


def remove_from_file(bank: str | Path, name: str, on_change: Any = None) -> list[str]:
    """Remove one class from a bank file in place (atomically), the other classes, their negatives and
    calibrations and the shared negatives kept as they are; ``on_change()``, when given, runs just before the file
    is written (the undo record). Returns the classes left."""
    meta = read_header(bank)
    entries, shared = read_bank(bank, meta["model_fingerprint"], None, meta["model_name"])
    if name not in meta["names"]:
        raise KeyError(f"no class named {name!r} in {bank}; it has {meta['names']}")
    rest = [e for e in entries if e.name != name]
    if not rest:
        raise ValueError(f"{name!r} is the last class of {bank}; delete the file to remove them all")
    if on_change is not None:
        on_change()
    save_bank(bank, rest, shared, meta["model_fingerprint"], meta["model_name"])
    return [e.name for e in rest]


def check_bank_path(bank: str | Path, create: bool = False) -> None:
    """The error loading ``bank`` would end with for its path (a folder; a missing file unless ``create``), raised
    before anything heavy is loaded."""
    if Path(bank).is_dir():
        raise IsADirectoryError(f"--bank {bank} is a folder; give the path of a bank file, e.g. {Path(bank) / 'site.classes'}")
    if not create and not Path(bank).exists():
        raise FileNotFoundError(f"no class bank at {bank} (make one with `airdet classes add NAME --image F --box "
                                f"X1,Y1,X2,Y2 --bank {bank}`)")
