"""The class commands the front-ends take from outside (the console's JSON bodies, the ROS node's topics): one
parser and one set of limits, so that every transport refuses the same requests with the same words. Nothing here
imports torch or a web framework.

A command is refused before anything is decoded or loaded: bodies over ``MAX_COMMAND_BYTES`` or nested deeper than
a few levels, more boxes or images than a class takes at once, booleans that are not JSON booleans (the string
"false" is no false), rates that are not finite, and image paths outside the folder the operator allowed.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .defaults import CALIBRATION_FRAMES, CALIBRATION_SHOT_FRAMES_RATE, MAX_SHOTS

MAX_COMMAND_BYTES = 64 * 1024
MAX_RATE = 100.0  # false alarms per frame: beyond it a calibration means nothing


def bounded_json(text: str | bytes, what: str, max_bytes: int = MAX_COMMAND_BYTES, max_depth: int = 8) -> Any:
    """``json.loads`` after refusing, without parsing, a body over ``max_bytes`` or nested deeper than ``max_depth``
    (Python's parser recurses: 100,000 nested lists raised RecursionError, a 500 and a reset connection)."""
    if isinstance(text, str):
        text = text.encode()
    if len(text) > max_bytes:
        raise ValueError(f"{what}: {len(text)} bytes of JSON, over the limit of {max_bytes}")
    depth, in_string, escaped = 0, False, False
    for byte in text:
        if in_string:
            escaped, in_string = (False, True) if escaped else (byte == 0x5C, byte != 0x22)
        elif byte == 0x22:
            in_string = True
        elif byte in (0x5B, 0x7B):
            depth += 1
            if depth > max_depth:
                raise ValueError(f"{what}: JSON nested deeper than {max_depth} levels")
        elif byte in (0x5D, 0x7D):
            depth -= 1
    try:
        return json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{what}: not valid JSON ({e})") from None


def strict_bool(value: Any, what: str) -> bool:
    """A JSON boolean; anything else (the string "false", 0, null) is refused, not read as truthy."""
    if not isinstance(value, bool):
        raise ValueError(f"{what}: true or false, got {value!r}")
    return value


def check_rate(value: Any, what: str = "rate") -> float:
    """False alarms per frame: a finite number in (0, ``MAX_RATE``] (1e400 is infinity in JSON, not a rate)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{what}: a number of false alarms per frame, got {value!r}")
    if not math.isfinite(value) or not 0 < value <= MAX_RATE:
        raise ValueError(f"{what}: false alarms per frame, a number in (0, {MAX_RATE:g}], got {value!r}")
    return float(value)


def image_paths(value: Any, root: Path | None, max_count: int, what: str = "images") -> list[Path] | None:
    """A list of at most ``max_count`` image paths, each inside ``root`` once resolved (symbolic links and ``..``
    followed); None stays None. With no ``root`` no path is taken: the node reads only what the operator allowed."""
    if value is None:
        return None
    if not isinstance(value, list) or not all(isinstance(p, str) for p in value):
        raise ValueError(f"{what}: a list of image paths")
    if len(value) > max_count:
        raise ValueError(f"{what}: {len(value)} paths, at most {max_count}")
    if root is None:
        raise ValueError(f"{what}: image paths are not taken here (no image folder is allowed: start the node with "
                         "~image_root:=DIR to register from files in DIR)")
    base = root.resolve()
    out = []
    for p in value:
        path = (base / p).resolve()
        if base not in path.parents and path != base:
            raise ValueError(f"{what}: {p!r} lies outside the allowed image folder {root}")
        out.append(path)
    return out


@dataclass
class ClassCommand:
    """A checked add_class / add_shots / add_negatives / remove_class command."""

    name: str | None  # None: negatives that guard every class
    boxes: list[list[float]]
    images: list[Path] | None  # None: the boxes lie on a received frame
    replace: bool = False
    camera: str | None = None  # which camera's frame (several cameras: the ROS 2 node); None: the first
    stamp: tuple[int, int] | None = None  # that frame's header stamp (sec, nanosec); None: the newest


def parse_class_command(text: str | bytes, kind: str, root: Path | None = None, max_shots: int = MAX_SHOTS
                        ) -> ClassCommand:
    """``{"name": ..., "boxes": [[x1, y1, x2, y2], ...], "images": [paths]?, "replace": false?, "camera": topic?,
    "stamp": {"sec": s, "nanosec": ns}?}``, checked (``camera`` and ``stamp`` pick the received frame the boxes lie
    on, where a node keeps several).

    Raises:
        ValueError: a malformed body, an unknown field, a name that is not a string (null only for add_negatives),
            no box or more than ``max_shots``, a box that is not four finite numbers, images not one per box, or
            paths outside ``root``.
    """
    req = bounded_json(text or b"{}", f"{kind} (JSON)", max_depth=4)
    allowed = {"name"} | ({"boxes", "images", "camera", "stamp"} if kind != "remove_class" else set()) | (
        {"replace"} if kind == "add_class" else set())
    if not isinstance(req, dict) or set(req) - allowed or "name" not in req:
        raise ValueError(f"{kind}: expected a JSON object with {', '.join(sorted(allowed))}")
    name = req["name"]
    if not (isinstance(name, str) or (kind == "add_negatives" and name is None)):
        raise ValueError(f"{kind}: 'name' must be a class name" + (" (null: every class)" if kind == "add_negatives"
                                                                   else ""))
    if kind == "remove_class":
        return ClassCommand(name, [], None)
    boxes = req.get("boxes")
    if not isinstance(boxes, list) or not 1 <= len(boxes) <= max_shots:
        raise ValueError(f"{kind}: 'boxes' must be a list of 1 to {max_shots} boxes [x1, y1, x2, y2]")
    for i, b in enumerate(boxes):
        if not (isinstance(b, list) and len(b) == 4 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in b)):
            raise ValueError(f"{kind}: box {i} must be four finite numbers [x1, y1, x2, y2], got {b!r}")
    images = image_paths(req.get("images"), root, max_shots, f"{kind}: images")
    if images is not None and len(images) != len(boxes):
        raise ValueError(f"{kind}: {len(images)} images but {len(boxes)} boxes (one box per image)")
    replace = strict_bool(req.get("replace", False), f"{kind}: replace")
    camera, stamp = req.get("camera"), req.get("stamp")
    if camera is not None and not isinstance(camera, str):
        raise ValueError(f"{kind}: 'camera' must be an image topic, got {camera!r}")
    if stamp is not None:
        ok = isinstance(stamp, dict) and set(stamp) == {"sec", "nanosec"} and all(
            isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**63 for v in stamp.values())
        if not ok:
            raise ValueError(f'{kind}: \'stamp\' must be {{"sec": int, "nanosec": int}}, got {stamp!r}')
        stamp = (stamp["sec"], stamp["nanosec"])
    return ClassCommand(name, [[float(v) for v in b] for b in boxes], images, replace, camera, stamp)


def parse_calibrate_command(text: str | bytes, root: Path | None = None, max_images: int = CALIBRATION_FRAMES
                            ) -> tuple[float, list[Path] | None, bool]:
    """``{"rate": 0.01, "images": [paths], "view": false}`` (each optional), checked: (rate, images, view)."""
    req = bounded_json(text or b"{}", "calibrate (JSON)", max_depth=3)
    if not isinstance(req, dict) or set(req) - {"rate", "images", "view"}:
        raise ValueError('calibrate: expected JSON {"rate": 0.01, "images": [paths], "view": false} (each optional)')
    return (check_rate(req.get("rate", CALIBRATION_SHOT_FRAMES_RATE), "calibrate: rate"),
            image_paths(req.get("images"), root, max_images, "calibrate: images"),
            strict_bool(req.get("view", False), "calibrate: view"))
