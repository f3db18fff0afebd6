"""Turning user images (paths, PIL images, arrays of any common depth and channel count) into HWC uint8 RGB."""
from __future__ import annotations

import hashlib
import math
import os
import secrets
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Union

import numpy as np
from PIL import Image, UnidentifiedImageError

from .defaults import SUPPORT_CONTEXT, SUPPORT_SIZE

if TYPE_CHECKING:
    import torch

ImageLike = Union[str, os.PathLike, Image.Image, np.ndarray]

# The largest image file decoded, in pixels (width x height): a 50-megapixel frame is ~150 MB as RGB and several
# times that through the detector. A small PNG can declare 40000 x 40000 pixels and expand to gigabytes: such a
# decompression bomb is refused from its header, before decoding. Raise it with AIRDET_MAX_PIXELS or by setting
# this attribute; Pillow's own global limit is never changed.
MAX_PIXELS = int(os.environ.get("AIRDET_MAX_PIXELS", 50_000_000))
# What an image file from outside may be (Pillow opens any format it knows by content: EPS would run Ghostscript).
IMAGE_FORMATS = ("JPEG", "PNG", "BMP", "TIFF", "WEBP", "PPM", "GIF")


def check_pixels(width: int, height: int, what: str) -> None:
    """ValueError for an image over ``MAX_PIXELS`` (read from a header before anything is decoded)."""
    if int(width) * int(height) > MAX_PIXELS:
        raise ValueError(f"{what}: {width}x{height} = {int(width) * int(height) / 1e6:.0f} megapixels, over the "
                         f"limit of {MAX_PIXELS / 1e6:.0f} (a decompression bomb, or set AIRDET_MAX_PIXELS)")


def check_encoded(data: bytes | np.ndarray, what: str = "image") -> None:
    """Refuse encoded image bytes (a compressed ROS message, say) before they are decoded: their format must be one
    of ``IMAGE_FORMATS`` and the size their header declares within ``MAX_PIXELS`` (a few-MB PNG can declare
    gigapixels, which OpenCV would allocate). Reads the header only.

    Raises:
        ValueError: not an image of those formats, or over the pixel limit.
    """
    import io

    raw = data.tobytes() if isinstance(data, np.ndarray) else bytes(data)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(raw), formats=IMAGE_FORMATS) as img:
                size = img.size
    except Image.DecompressionBombError as e:
        raise ValueError(f"{what}: refused as a decompression bomb ({e})") from e
    except (UnidentifiedImageError, OSError, SyntaxError) as e:
        raise ValueError(f"{what}: the data is not an image of {', '.join(IMAGE_FORMATS)} ({type(e).__name__})") from e
    check_pixels(*size, what)


def _to_uint8(arr: np.ndarray, what: str) -> np.ndarray:
    if arr.dtype.byteorder not in ("=", "|"):  # e.g. big-endian '>u2' from a file or a ROS message: same values
        arr = arr.astype(arr.dtype.newbyteorder("="))
    if arr.dtype == np.uint8:
        return arr
    if arr.dtype == np.uint16:
        return ((arr.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)
    if arr.dtype == np.bool_:
        return arr.astype(np.uint8) * 255
    if np.issubdtype(arr.dtype, np.floating):
        if not np.isfinite(arr).all() or arr.min() < 0 or arr.max() > 1:
            raise ValueError(f"{what}: a float image must hold finite values in [0, 1]")
        return np.round(arr * 255).astype(np.uint8)
    if np.issubdtype(arr.dtype, np.integer):
        if arr.min() < 0 or arr.max() > 255:
            raise ValueError(f"{what}: integer image values must lie in [0, 255] (or use uint16)")
        return arr.astype(np.uint8)
    raise ValueError(f"{what}: unsupported image dtype {arr.dtype}")


def _from_array(arr: np.ndarray, what: str) -> np.ndarray:
    if arr.ndim == 3 and arr.shape[2] in (1, 2, 3, 4):
        channels = arr.shape[2]
    elif arr.ndim == 2:
        channels = 0
    else:
        raise ValueError(f"{what}: expected an HxW or HxWxC (C in 1-4) image array, got shape {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"{what}: empty image of shape {arr.shape}")
    arr = _to_uint8(arr, what)
    if channels == 0:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    elif channels in (1, 2):  # gray (+ alpha): drop alpha, replicate gray
        arr = np.repeat(arr[:, :, :1], 3, axis=2)
    elif channels == 4:  # RGBA: drop alpha
        arr = arr[:, :, :3]
    arr = np.ascontiguousarray(arr)
    return arr if arr.flags.writeable else arr.copy()


def _from_pil(img: Image.Image, what: str) -> np.ndarray:
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        arr = np.asarray(img)
        if img.mode == "I" and (arr.max() > 65535 or arr.min() < 0):
            raise ValueError(f"{what}: a 32-bit integer image must hold values in [0, 65535] (read as 16-bit); got "
                             f"[{arr.min()}, {arr.max()}]")
        return _from_array(arr.astype(np.uint16), what)
    if img.mode == "F":
        return _from_array(np.asarray(img), what)
    return _from_array(np.asarray(img.convert("RGB")), what)


def load_image(image: ImageLike, what: str = "image") -> np.ndarray:
    """Any supported image input -> [H, W, 3] uint8 RGB.

    Accepts a path, a PIL image, or an array (HxW, HxWx1/2/3/4; uint8, uint16, bool, or float in [0, 1]).
    Grayscale is replicated, alpha is dropped, 16-bit is rescaled.

    Raises:
        FileNotFoundError: a path that does not exist.
        ValueError: a file that is not a decodable image, or an array that is not an image.
    """
    if isinstance(image, (str, os.PathLike)):
        path = Path(image)
        if not path.is_file():
            raise FileNotFoundError(f"{what}: no such file: {path}")
        try:
            with warnings.catch_warnings():
                # our own limit below replaces Pillow's warning; its hard error is caught as a bomb too
                warnings.simplefilter("ignore", Image.DecompressionBombWarning)
                with Image.open(path, formats=IMAGE_FORMATS) as img:
                    check_pixels(*img.size, f"{what} {path}")
                    img.load()
                    return _from_pil(img, f"{what} {path}")
        except Image.DecompressionBombError as e:
            raise ValueError(f"{what}: {path} is refused as a decompression bomb ({e})") from e
        except (UnidentifiedImageError, OSError) as e:
            raise ValueError(f"{what}: cannot decode {path} as an image ({e})") from e
    if isinstance(image, Image.Image):
        check_pixels(*image.size, what)
        return _from_pil(image, what)
    if isinstance(image, np.ndarray):
        if image.ndim >= 2:
            check_pixels(image.shape[1], image.shape[0], what)
        return _from_array(image, what)
    raise TypeError(f"{what}: expected a path, PIL image or numpy array, got {type(image).__name__}")


def _sweep_stale_temporaries(path: Path) -> None:
    """Remove temporaries of earlier writes to ``path`` whose writer process is gone (killed mid-write)."""
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        parts = tmp.name[len(path.name) + 2: -len(".tmp")].split(".")
        if len(parts) != 2 or not parts[0].isdigit():
            continue
        pid = int(parts[0])
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)  # still running (maybe writing right now): leave its file alone
        except ProcessLookupError:
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass
        except PermissionError:
            pass  # another user's live process


def atomic_write_bytes(path: str | os.PathLike, data: bytes, mode: int = 0o666) -> None:
    """Write to a temporary file in the same folder, fsync, then rename: readers see the old or the new file.

    The temporary is named ``.<name>.<pid>.<random>.tmp``; it is removed if the write fails, and a successful
    write sweeps the temporaries that killed writers left behind. The file gets ``mode`` less the process umask, as
    ``open()`` would give it (``mkstemp`` would make it 0600), and never group or other write whatever the umask;
    pass ``mode=0o600`` for secrets. A ``path`` that is a symbolic link is written through to its target (the link
    stays a link).
    """
    path = Path(path)
    if path.is_symlink():
        path = Path(os.path.realpath(path))
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder; give a file path to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = str(path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(6)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), mode)
    try:
        if hasattr(os, "fchmod"):
            os.fchmod(fd, os.fstat(fd).st_mode & 0o7755)  # umask 000 must not make a bank writable by all
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _sweep_stale_temporaries(path)


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes, read in 4 MiB blocks (large caches and weight files stay out of memory)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


# -- support crops: what a support image becomes before the backbone (the query's counterpart is the model's
# ImageTransform); the API, evaluation and training all cut them here, by the paper's procedure -------------------
def crop_support(image: np.ndarray, box_xyxy: np.ndarray | list[float], size: int = SUPPORT_SIZE,
                 context: int = SUPPORT_CONTEXT) -> tuple[np.ndarray, np.ndarray]:
    """Cut a square support crop centred on the box.

    The square's side is the box's long side plus ``context`` pixels on each end; parts of the square outside the
    image are zero (the release clips to the image and zero-pads to a square, which is the same). It is resized to
    ``size`` x ``size`` with bilinear interpolation.

    Args:
        image: [H, W, 3] uint8 RGB.
        box_xyxy: the object box, XYXY in image pixels.
        size: side of the output crop.
        context: margin in pixels around the box's long side.

    Returns:
        (crop [size, size, 3] uint8, box [4] float32 XYXY in crop pixels).
    """
    x1, y1, x2, y2 = (float(v) for v in box_xyxy)
    side = int(math.ceil(max(x2 - x1, y2 - y1) + 2 * context))
    ox = int(math.floor((x1 + x2) / 2 - side / 2))
    oy = int(math.floor((y1 + y2) / 2 - side / 2))
    h, w = image.shape[:2]
    canvas = np.zeros((side, side, 3), dtype=np.uint8)
    sx0, sy0, sx1, sy1 = max(ox, 0), max(oy, 0), min(ox + side, w), min(oy + side, h)
    canvas[sy0 - oy: sy1 - oy, sx0 - ox: sx1 - ox] = image[sy0:sy1, sx0:sx1]
    crop = np.array(Image.fromarray(canvas).resize((size, size), Image.BILINEAR))
    scale = size / side
    box = np.array([(x1 - ox) * scale, (y1 - oy) * scale, (x2 - ox) * scale, (y2 - oy) * scale], dtype=np.float32)
    return crop, box


def support_tensors(shots: list[tuple[np.ndarray, list[float]]], size: int, context: int
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Crop K (image, box) shots: ([K, 3, S, S] uint8, [K, 4] boxes in crop pixels)."""
    import torch  # here: the rest of this module serves callers that never load torch

    crops, boxes = zip(*(crop_support(img, box, size, context) for img, box in shots))
    return (torch.from_numpy(np.stack(crops)).permute(0, 3, 1, 2).contiguous(),
            torch.from_numpy(np.stack(boxes)))
