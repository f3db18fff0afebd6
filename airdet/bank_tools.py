"""Class banks from the shell (``airdet classes``): add classes from boxes or a COCO file, list, remove, and a
contact sheet of every class's support crops, the first thing to look at when a class misfires.

Listing, removing and drawing work on the file alone (no model is loaded); adding needs the model that will
detect with the bank, and refuses a bank another model made.
"""
from __future__ import annotations

import hashlib
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

from .class_bank import BankEntry, ClassBank, ClassBankError
from .defaults import CALIBRATION_FRAMES
from .images import atomic_write_bytes


def check_bank_path(bank: str | Path, create: bool = False) -> None:
    """The error loading ``bank`` would end with for its path (a folder; a missing file unless ``create``), raised
    before anything heavy is loaded."""
    if Path(bank).is_dir():
        raise IsADirectoryError(f"--bank {bank} is a folder; give the path of a bank file, e.g. {Path(bank) / 'site.classes'}")
    if not create and not Path(bank).exists():
        raise FileNotFoundError(f"no class bank at {bank} (make one with `airdet classes add NAME --image F --box "
                                f"X1,Y1,X2,Y2 --bank {bank}`)")


def load_bank_into(det: Any, bank: str | Path, create: bool = False) -> None:
    """Load ``bank`` into ``det`` (refusing another model's bank). With ``create``, a missing file is an empty bank."""
    check_bank_path(bank, create)
    if Path(bank).exists():
        det.load_classes(bank)


class BankSaveError(OSError):
    """The class bank could not be written; the detector's classes were put back as they were."""


def persist_bank(det: Any, bank: str | Path | None) -> None:
    """Save ``det``'s classes to ``bank`` atomically (None: nowhere); with no class left, remove the file.

    Raises:
        BankSaveError: the file could not be written or removed (naming the file and the reason).
    """
    if bank is None:
        return
    bank = Path(bank)
    try:
        if det.classes:
            det.save_classes(bank)
        elif bank.exists():
            bank.unlink()  # an empty bank is no file
    except OSError as e:
        raise BankSaveError(f"could not save the class bank {bank}: {e.strerror or e}; nothing was changed") from e


def change_and_persist(det: Any, bank: str | Path | None, change) -> None:
    """Apply ``change()`` to ``det``'s classes, then ``persist_bank``; if the save fails every class is put back as
    it was (replaced classes included, in their order), so memory always agrees with the disk (the console and the
    ROS node change classes this way)."""
    before = det.bank_state() if hasattr(det, "bank_state") else det.class_entries()
    change()
    try:
        persist_bank(det, bank)
    except BaseException:
        if hasattr(det, "bank_state"):
            det.restore_bank_state(before)
        else:  # a classical baseline: classes only
            det.replace_classes(before)
        raise


def add_and_persist(det: Any, bank: str | Path | None, name: str, images: list, boxes: list,
                    replace: bool = False) -> None:
    """``det.add_class`` then ``persist_bank``, all or nothing (``change_and_persist``)."""
    change_and_persist(det, bank, lambda: det.add_class(name, images, boxes, replace=replace))


def add_negatives_and_persist(det: Any, bank: str | Path | None, name: str | None, images: list, boxes: list
                              ) -> int:
    """``det.add_negatives`` then ``persist_bank``, all or nothing; returns the negative count afterwards."""
    out: list[int] = []
    change_and_persist(det, bank, lambda: out.append(det.add_negatives(name, images, boxes)))
    return out[0]


def remove_and_persist(det: Any, bank: str | Path | None, name: str) -> None:
    """``det.remove_class`` then ``persist_bank``, all or nothing (``change_and_persist``)."""
    change_and_persist(det, bank, lambda: det.remove_class(name))


class ShotFrames:
    """The frames shots were boxed on in this run, each with its boxes: frames of the place whose boxed objects are
    left out, what ``calibrate(background=..., ignore=...)`` takes (the console's and the ROS node's calibrate).

    A frame given again (the same pixels: the console uploads a frame once per box on it) gathers its boxes in one
    entry. The newest ``max_frames`` are kept, in memory only, each shrunk to a short side of at most
    ``short_side`` (the accurate profile's largest query scale; detection shrinks them further), so that 60 frames
    of a 1080p camera hold 170 MB, not 370.
    """

    def __init__(self, max_frames: int = CALIBRATION_FRAMES, short_side: int = 720) -> None:
        if max_frames < 1 or short_side < 1:
            raise ValueError(f"max_frames and short_side must be at least 1, got {max_frames}, {short_side}")
        self.max_frames, self.short_side = max_frames, short_side
        self._frames: OrderedDict[bytes, tuple[np.ndarray, float, list[list[float]]]] = OrderedDict()

    def record(self, images: list[np.ndarray], boxes: list[list[float]]) -> None:
        """Keep each [H, W, 3] uint8 image with its XYXY box (pixels), one box per image (as ``add_class``)."""
        for image, box in zip(images, boxes):
            image = np.ascontiguousarray(image)
            h = hashlib.blake2b(str(image.shape).encode(), digest_size=16)
            h.update(image.data)
            key = h.digest()
            if key not in self._frames:
                self._frames[key] = (*self._shrunk(image), [])
            frame, scale, kept = self._frames[key]
            box = [float(v) * scale for v in box]
            if box not in kept:
                kept.append(box)
            self._frames.move_to_end(key)
            while len(self._frames) > self.max_frames:
                self._frames.popitem(last=False)

    def _shrunk(self, image: np.ndarray) -> tuple[np.ndarray, float]:
        """A copy of ``image`` (the caller may reuse its buffer) with a short side of at most ``short_side``."""
        scale = min(1.0, self.short_side / min(image.shape[:2]))
        if scale == 1.0:
            return image.copy(), 1.0
        size = (max(1, round(image.shape[1] * scale)), max(1, round(image.shape[0] * scale)))
        return np.asarray(Image.fromarray(image).resize(size, Image.BILINEAR)), scale

    def __len__(self) -> int:
        return len(self._frames)

    def frames(self) -> tuple[list[np.ndarray], list[list[list[float]]]]:
        """(frames, each frame's boxes in its own pixels), oldest first."""
        return [f for f, _, _ in self._frames.values()], [list(b) for _, _, b in self._frames.values()]


def calibrate_and_persist(det: Any, bank: str | Path | None, shots: ShotFrames, background: list[np.ndarray],
                          rate: float) -> tuple[dict[str, float | None], int]:
    """Calibrate ``det``'s classes against the frames their shots were boxed on (their objects left out) and
    ``background``, frames holding none of the classes; turn calibrated scores on; ``persist_bank``. All or nothing:
    if the calibration or the save fails, the classes' calibrations, the frames the detector kept and its score
    mode are put back as they were.

    Returns:
        (each class's shift, the number of frames calibrated on).

    Raises:
        ValueError: no class, no frame to calibrate on, a bad rate, or a detector without calibration.
    """
    if not hasattr(det, "calibrate"):
        raise ValueError(f"{type(det).__name__} has no score calibration (a classical baseline)")
    if not det.classes:
        raise ValueError("no class registered: nothing to calibrate")
    frames, ignore = shots.frames()
    frames, ignore = frames + list(background), ignore + [[] for _ in background]
    if not frames:
        raise ValueError("nothing to calibrate on: box the classes' shots on frames in this run, or give frames "
                         "that hold none of the classes (a saved bank: `airdet classes calibrate`)")
    out: dict[str, float | None] = {}

    def change() -> None:
        out.update(det.calibrate(background=frames, rate=rate, ignore=ignore))
        det.set_calibrated_scores(True)

    _change_calibration_and_persist(det, bank, change)
    return out, len(frames)


def set_calibrated_scores_and_persist(det: Any, bank: str | Path | None, on: bool) -> None:
    """``det.set_calibrated_scores(on)`` (turning them on calibrates a class without a calibration from its shots:
    a change of the bank), then ``persist_bank``; all or nothing, as ``calibrate_and_persist``."""
    if not hasattr(det, "set_calibrated_scores"):
        if on:
            raise ValueError(f"{type(det).__name__} has no score calibration (a classical baseline)")
        return
    _change_calibration_and_persist(det, bank, lambda: det.set_calibrated_scores(on))


def _change_calibration_and_persist(det: Any, bank: str | Path | None, change) -> None:
    """``change()``, then ``persist_bank``, as ``change_and_persist`` but also undone when ``change`` itself fails:
    the classes (their calibrations), the frames the detector kept for calibration and its score mode are put back
    as they were."""
    kept = (det.calibration_background, det.calibration_ignore, det.calibration_rate, det.calibrated_scores)
    before = det.bank_state()
    try:
        change()
        persist_bank(det, bank)
    except BaseException:
        det.restore_bank_state(before)
        det.calibration_background, det.calibration_ignore, det.calibration_rate, det.calibrated_scores = kept
        raise


def parse_box(text: str) -> list[float]:
    """``"X1,Y1,X2,Y2"`` -> four floats (pixels)."""
    try:
        box = [float(v) for v in text.replace(" ", "").split(",")]
    except ValueError as e:
        raise ValueError(f"--box {text!r}: expected X1,Y1,X2,Y2 in pixels, e.g. --box 10,20,110,220") from e
    if len(box) != 4:
        raise ValueError(f"--box {text!r}: expected 4 numbers X1,Y1,X2,Y2, got {len(box)}")
    return box


def coco_shots(coco_json: str | Path, images: str | Path | None = None, shots: int = 5
               ) -> list[tuple[str, list[Path], list[list[float]]]]:
    """(name, image paths, XYXY boxes) of every category of a COCO file, its first ``shots`` non-crowd boxes by
    annotation id, in category-id order. Raises ValueError for a category with no usable box."""
    from .data.dataset import load_coco

    if shots < 1:
        raise ValueError(f"--shots must be at least 1, got {shots}")
    data = load_coco(coco_json, images)
    seen: dict[str, int] = {}
    for cid, name in sorted(data.categories.items()):
        if name in seen:
            raise ValueError(f"{coco_json}: categories {seen[name]} and {cid} are both named {name!r}; a class bank "
                             "needs one name per class")
        seen[name] = cid
    dropped = ", ".join(f"{n} {why}" for why, n in data.skipped.items())
    plan = []
    for cid, name in sorted(data.categories.items()):
        anns = [a for a in sorted(data.annotations_of_category(cid), key=lambda a: a.id) if not a.iscrowd][:shots]
        if not anns:
            raise ValueError(f"{coco_json}: category {name!r} has no (non-crowd) box to register it from"
                             + (f" (boxes dropped while loading: {dropped})" if dropped else ""))
        plan.append((name, [data.image_path(a.image_id) for a in anns], [list(a.bbox_xyxy) for a in anns]))
    return plan


def evenly(items: list, at_most: int | None) -> list:
    """At most ``at_most`` of ``items`` (None: all), spread evenly from the first to the last, in order."""
    if at_most is None or at_most >= len(items):
        return list(items)
    if at_most < 1:
        raise ValueError(f"at_most must be at least 1, got {at_most}")
    picks = np.linspace(0, len(items) - 1, at_most).round().astype(int) if at_most > 1 else np.array([0])
    return [items[i] for i in picks]


def coco_frames(coco_json: str | Path, images: str | Path | None = None, frames: int | None = None
                ) -> tuple[list[Path], list[list[list[float]]]]:
    """(image paths, each image's XYXY boxes) of a COCO file's images in id order, every box crowd or not (each
    marks an object, not background); ``frames``: at most that many, spread evenly over the file. What
    ``calibrate(background=..., ignore=...)`` takes: frames of the place, their objects left out."""
    from .data.dataset import load_coco

    data = load_coco(coco_json, images)
    ids = sorted(data.images)
    if not ids:
        raise ValueError(f"{coco_json} holds no image")
    ids = evenly(ids, frames)
    return ([data.image_path(i) for i in ids],
            [[list(a.bbox_xyxy) for a in data.annotations_of_image(i)] for i in ids])


def add_from_coco(det: Any, coco_json: str | Path, images: str | Path | None = None, shots: int = 5,
                  progress: bool = True, replace: bool = False) -> list[tuple[str, int]]:
    """Register every category of a COCO file from its first ``shots`` boxes (file order, crowd boxes skipped).

    Returns:
        (name, shots used) per category, in the file's category order. All or nothing: a failing category leaves
        the detector's bank as it was.

    Raises:
        ValueError: a category with no usable box, a bad box or image (named in the message).
    """
    from tqdm import tqdm

    plan = coco_shots(coco_json, images, shots)
    before = det.classes
    added = []
    try:
        for name, paths, boxes in tqdm(plan, desc="registering classes", unit="class", disable=not progress):
            det.add_class(name, paths, boxes, replace=replace)
            added.append((name, len(paths)))
    except BaseException:
        for name, _ in added:  # undo: the bank is either fully extended or unchanged
            if name not in before:
                det.remove_class(name)
        raise
    return added


def bank_entries(bank: str | Path) -> tuple[dict[str, Any], list[BankEntry]]:
    """(header, entries) of a bank file, without a model (its own fingerprint is taken as given)."""
    meta = ClassBank.read_metadata(bank)
    return meta, ClassBank.read(bank, meta["model_fingerprint"], None, meta["model_name"])


def remove_from_bank(bank: str | Path, name: str) -> list[str]:
    """Remove one class from a bank file in place (atomically). Returns the classes left."""
    meta = ClassBank.read_metadata(bank)
    entries, shared = ClassBank.read_bank(bank, meta["model_fingerprint"], None, meta["model_name"])
    if name not in meta["names"]:
        raise KeyError(f"no class named {name!r} in {bank}; it has {meta['names']}")
    rest = ClassBank()
    for e in entries:
        if e.name != name:
            rest.add(e.name, e.prototype, e.shots, supports=e.supports, negatives=e.negatives)
    rest.set_negatives(None, shared)
    if not len(rest):
        raise ValueError(f"{name!r} is the last class of {bank}; delete the file to remove them all")
    rest.save(bank, meta["model_fingerprint"], meta["model_name"])
    return rest.names


def contact_sheet(entries: list[BankEntry], out: str | Path, thumb: int = 128, title: str = "") -> Path:
    """One PNG: a row per class (its name, then each support crop with its box in green). Written atomically."""
    if not entries:
        raise ValueError("the bank is empty: nothing to draw")
    cols = max(e.shots for e in entries)
    label_w, pad, head = 180, 6, 24 if title else 0
    sheet = Image.new("RGB", (label_w + cols * (thumb + pad) + pad, head + len(entries) * (thumb + pad) + pad),
                      (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    if title:
        draw.text((pad, 6), title, fill=(0, 0, 0))
    for r, e in enumerate(entries):
        y = head + pad + r * (thumb + pad)
        draw.text((pad, y + thumb // 2 - 12), e.name[:28], fill=(0, 0, 0))
        draw.text((pad, y + thumb // 2 + 2), f"{e.shots} shot{'s' if e.shots > 1 else ''}", fill=(90, 90, 90))
        if e.supports is None:
            draw.text((label_w, y + thumb // 2 - 6), "(no crops stored: an older bank file)",
                      fill=(160, 0, 0))
            continue
        for k, (crop, box) in enumerate(zip(e.supports.crops, e.supports.boxes)):
            img = Image.fromarray(np.asarray(crop)).resize((thumb, thumb), Image.BILINEAR)
            s = thumb / crop.shape[0]
            ImageDraw.Draw(img).rectangle([float(v) * s for v in box], outline=(0, 200, 0), width=2)
            sheet.paste(img, (label_w + k * (thumb + pad), y))
    import io

    buf = io.BytesIO()
    sheet.save(buf, format="PNG")
    atomic_write_bytes(out, buf.getvalue())
    return Path(out)


__all__ = ["load_bank_into", "persist_bank", "ShotFrames", "calibrate_and_persist", "set_calibrated_scores_and_persist", "add_and_persist", "add_negatives_and_persist", "remove_and_persist", "change_and_persist", "BankSaveError", "parse_box", "add_from_coco", "bank_entries", "remove_from_bank",
           "contact_sheet", "ClassBankError"]
