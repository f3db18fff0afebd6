"""The frames a bank's shots were boxed on, kept beside the bank (opt-in: ``airdet classes add/add-shots
--keep-frames``), so that ``airdet classes calibrate --shots-frames`` can calibrate against the place the operator
boxed in, with no hand-written COCO file: the bank itself keeps only the support crops.

``BANK.frames/`` holds each distinct image once (named by its SHA-256, the file's own bytes) and ``frames.json``, a
COCO file whose annotations are the shots' boxes, one category per class. Calibration leaves those boxes out and
takes the rest of each frame as background (``coco_frames``). Bounded: at most ``MAX_FRAMES`` frames and
``MAX_BYTES`` in all; past either, the oldest frames go first. Every change writes the images first and the JSON
last, atomically, so an interrupted change leaves the previous record whole (a stray image is dropped next time).
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

from ..images import atomic_write_bytes

MAX_FRAMES = 50
MAX_BYTES = 200 * 1024 * 1024
RECORD = "frames.json"
SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp")


def frames_dir(bank: str | Path) -> Path:
    """Where a bank's shots' frames are kept: ``BANK.frames/`` beside it."""
    bank = Path(bank)
    return bank.with_name(bank.name + ".frames")


def _empty() -> dict:
    return {"images": [], "annotations": [], "categories": []}


def read_record(bank: str | Path) -> dict:
    """The kept frames' COCO record (empty when none are kept)."""
    path = frames_dir(bank) / RECORD
    if not path.is_file():
        return _empty()
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: the shots' frames record is unreadable ({e}); delete {frames_dir(bank)} and "
                         "register the shots again with --keep-frames") from e
    if not isinstance(record, dict) or not all(isinstance(record.get(k), list) for k in _empty()):
        raise ValueError(f"{path}: not a shots' frames record (a COCO file with images, annotations, categories)")
    return record


def _write(bank: Path, record: dict) -> None:
    folder = frames_dir(bank)
    atomic_write_bytes(folder / RECORD, json.dumps(record, indent=1).encode())
    kept = {im["file_name"] for im in record["images"]}
    for stray in folder.iterdir():  # images no record names: dropped, or left by an interrupted change
        if stray.name != RECORD and stray.name not in kept and stray.suffix.lower() in SUFFIXES:
            stray.unlink()


def keep_frames(bank: str | Path, name: str, images: list[str | Path], boxes: list[list[float]]) -> dict:
    """Keep the frames of class ``name``'s new shots (one box per image path) beside ``bank``.

    Returns ``{"frames": kept now, "dropped": oldest frames dropped to stay within the bounds}``.

    Raises:
        ValueError: an image is not a file of a known image type, or larger than ``MAX_BYTES`` alone.
    """
    bank = Path(bank)
    if len(images) != len(boxes):
        raise ValueError(f"keep_frames: {len(images)} images and {len(boxes)} boxes")
    record = read_record(bank)
    folder = frames_dir(bank)
    folder.mkdir(parents=True, exist_ok=True)
    by_file = {im["file_name"]: im for im in record["images"]}
    cats = {c["name"]: c for c in record["categories"]}
    if name not in cats:
        cats[name] = {"id": max([c["id"] for c in record["categories"]], default=0) + 1, "name": name}
        record["categories"].append(cats[name])
    from PIL import Image

    for path, box in zip(images, boxes):
        path = Path(path)
        if not path.is_file() or path.suffix.lower() not in SUFFIXES:
            raise ValueError(f"--keep-frames: {path} is not an image file ({', '.join(SUFFIXES)})")
        data = path.read_bytes()
        if len(data) > MAX_BYTES:
            raise ValueError(f"--keep-frames: {path} is {len(data)} bytes, over the {MAX_BYTES}-byte bound")
        file_name = hashlib.sha256(data).hexdigest()[:24] + path.suffix.lower()
        if file_name not in by_file:
            with Image.open(path) as im:
                width, height = im.size
            atomic_write_bytes(folder / file_name, data)
            by_file[file_name] = {"id": max([i["id"] for i in record["images"]], default=0) + 1,
                                  "file_name": file_name, "width": width, "height": height, "source": str(path),
                                  "bytes": len(data)}
            record["images"].append(by_file[file_name])
        x0, y0, x1, y1 = (float(v) for v in box)
        record["annotations"].append({"id": max([a["id"] for a in record["annotations"]], default=0) + 1,
                                      "image_id": by_file[file_name]["id"], "category_id": cats[name]["id"],
                                      "bbox": [x0, y0, x1 - x0, y1 - y0], "area": (x1 - x0) * (y1 - y0),
                                      "iscrowd": 0})
    dropped = 0
    while len(record["images"]) > MAX_FRAMES or sum(i.get("bytes", 0) for i in record["images"]) > MAX_BYTES:
        oldest = record["images"].pop(0)  # in the order they were kept
        record["annotations"] = [a for a in record["annotations"] if a["image_id"] != oldest["id"]]
        dropped += 1
    _write(bank, record)
    return {"frames": len(record["images"]), "dropped": dropped}


def forget_class(bank: str | Path, name: str) -> None:
    """Drop class ``name``'s boxes from the kept frames (a frame no box is left on goes too); nothing kept: no-op."""
    record = read_record(bank)
    ids = {c["id"] for c in record["categories"] if c["name"] == name}
    if not ids:
        return
    record["categories"] = [c for c in record["categories"] if c["id"] not in ids]
    record["annotations"] = [a for a in record["annotations"] if a["category_id"] not in ids]
    used = {a["image_id"] for a in record["annotations"]}
    record["images"] = [im for im in record["images"] if im["id"] in used]
    _write(Path(bank), record)


def shots_frames_coco(bank: str | Path) -> Path:
    """The COCO file of the frames kept beside ``bank``, for ``calibrate``.

    Raises:
        ValueError: no frame is kept (the message says how to keep them).
    """
    if not read_record(bank)["images"]:
        raise ValueError(f"no shots' frames are kept beside {bank}: register the shots with --keep-frames "
                         "(`airdet classes add NAME --image F --box B --bank BANK --keep-frames`), or calibrate "
                         "with --background or --from-coco")
    return frames_dir(bank) / RECORD
