"""Still images: one file, a folder (recursive, sorted) or a glob pattern. Unreadable files are skipped and named."""
from __future__ import annotations

import glob
from collections.abc import Iterator
from pathlib import Path

from ..images import load_image
from .frame import Frame, SourceError

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")


def _has_glob(spec: str) -> bool:
    return any(c in spec for c in "*?[")


class ImageFiles:
    """Images from a file, a folder or a glob, in sorted path order.

    Args:
        spec: an image path, a folder (searched recursively for ``IMAGE_EXTENSIONS``, any case) or a glob
            (``**`` recurses).

    Attributes:
        skipped: (path, reason) of every file that could not be decoded; the iteration goes on past them.

    Raises:
        SourceError: nothing matches, or a folder holds no image.
    """

    kind = "images"

    def __init__(self, spec: str | Path) -> None:
        spec = str(spec)
        path = Path(spec)
        if path.is_dir():
            self.root = path
            self.paths = sorted(p for p in path.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS)
            if not self.paths:
                raise SourceError(f"folder {path} holds no image ({', '.join(IMAGE_EXTENSIONS)})")
        elif path.is_file():
            self.root, self.paths = path.parent, [path]
        elif _has_glob(spec):
            self.paths = sorted(Path(p) for p in glob.glob(spec, recursive=True) if Path(p).is_file())
            if not self.paths:
                raise SourceError(f"no file matches {spec!r}")
            prefix = spec[: min(spec.index(c) for c in "*?[" if c in spec)]
            self.root = Path(prefix) if prefix.endswith("/") else Path(prefix).parent
        else:
            raise SourceError(f"no such source: {spec} (an image, folder, glob, video, ROS bag or camera index)")
        self.skipped: list[tuple[str, str]] = []

    def __len__(self) -> int:
        return len(self.paths)

    def _name(self, path: Path) -> str:
        try:
            return str(path.relative_to(self.root))
        except ValueError:
            return str(path)

    def __iter__(self) -> Iterator[Frame]:
        for i, path in enumerate(self.paths):
            try:
                image = load_image(path)
            except (ValueError, OSError) as e:
                self.skipped.append((str(path), str(e)))
                continue
            yield Frame(i, image, self._name(path))

    def close(self) -> None:
        pass
