"""Object and background sources of the synthetic benchmark, with the filter report.

Objects are RGBA cut-outs, cropped to their alpha box and capped at ``MAX_SIDE`` pixels:
- ``clipart``: openclipart-png drawings (public domain), class groups = leaf folders;
- ``emoji``: Noto Color Emoji glyphs rendered with Pillow (Apache-2.0), groups = Unicode blocks of 64 code points;
- ``photo``: tuxpaint-stamps photographs already cut out (GPL: used at run time, never committed), groups = folders;
- ``procedural``: shapes drawn here (the ``tiny`` preset), groups = shape families, textured ones = "photo" domain.
Backgrounds: KDE and GNOME wallpapers and scikit-image's bundled photos and textures.
"""
from __future__ import annotations

import contextlib
import hashlib
import unicodedata
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

MAX_SIDE = 256  # objects are stored at most this large; scenes scale them further
OPENCLIPART = Path("/usr/share/openclipart/png")
TUXPAINT = Path("/usr/share/tuxpaint/stamps")
EMOJI_FONT = Path("/usr/share/fonts/truetype/noto/NotoColorEmoji.ttf")
WALLPAPER_DIRS = (Path("/usr/share/wallpapers"), Path("/usr/share/backgrounds/gnome"))
DEBIAN_PACKAGES = ("openclipart-png", "fonts-noto-color-emoji", "tuxpaint-stamps-default",
                   "plasma-workspace-wallpapers", "gnome-backgrounds")


@dataclass(frozen=True)
class ObjectAsset:
    """One object (an instance). ``domain`` is "drawing" (clipart, emoji, flat procedural) or "photo"."""

    source: str
    group: str
    key: str  # unique id: relative path, emoji code point, or procedural recipe
    domain: str
    path: str = ""

    @property
    def name(self) -> str:
        return f"{self.source}:{self.key}"


@dataclass
class SourceReport:
    found: Counter = field(default_factory=Counter)
    kept: Counter = field(default_factory=Counter)
    filtered: Counter = field(default_factory=Counter)  # reason -> count

    def lines(self) -> list[str]:
        out = [f"{s}: {self.found[s]} found, {self.kept[s]} kept" for s in sorted(self.found)]
        out += [f"  filtered, {r}: {n}" for r, n in sorted(self.filtered.items())]
        return out


def _crop_alpha(rgba: np.ndarray, min_alpha: int = 16) -> np.ndarray | None:
    ys, xs = np.nonzero(rgba[..., 3] >= min_alpha)
    if len(ys) == 0:
        return None
    return rgba[ys.min(): ys.max() + 1, xs.min(): xs.max() + 1]


def _fit(rgba: np.ndarray, max_side: int = MAX_SIDE) -> np.ndarray:
    h, w = rgba.shape[:2]
    s = max_side / max(h, w)
    if s >= 1:
        return rgba
    return np.asarray(Image.fromarray(rgba).resize((max(1, round(w * s)), max(1, round(h * s))), Image.LANCZOS))


def check_cutout(rgba: np.ndarray | None, reason_counter: Counter, min_side: int = 16,
                 min_fill: float = 0.05, require_transparency: bool = True) -> bool:
    """Reject near-empty cut-outs and ones without transparency (placeholders, full-frame pictures)."""
    if rgba is None:
        reason_counter["empty alpha"] += 1
        return False
    h, w = rgba.shape[:2]
    alpha = rgba[..., 3]
    if min(h, w) < min_side:
        reason_counter["smaller than 16 px"] += 1
        return False
    fill = float((alpha >= 16).mean())
    if fill < min_fill:
        reason_counter["near-empty (under 5% opaque)"] += 1
        return False
    if require_transparency and fill > 0.995 and alpha.min() >= 250:
        reason_counter["no transparency (placeholder or full frame)"] += 1
        return False
    return True


@contextlib.contextmanager
def _trusted_source_images() -> Iterator[None]:
    """Lift PIL's decompression-bomb limit while opening the benchmark's own Debian source files (whose size is
    checked before decoding), and put it back afterwards: it guards every other image the process opens."""
    saved = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = None
    try:
        yield
    finally:
        Image.MAX_IMAGE_PIXELS = saved


def load_file_cutout(path: str | Path, max_pixels: int = 16_000_000) -> np.ndarray | None:
    """An RGBA cut-out from a PNG, or None if oversized or undecodable."""
    with _trusted_source_images(), Image.open(path) as img:
        if img.width * img.height > max_pixels:
            return None
        img.draft("RGBA", (MAX_SIDE * 2, MAX_SIDE * 2))
        if max(img.size) > 2 * MAX_SIDE:
            img.thumbnail((2 * MAX_SIDE, 2 * MAX_SIDE), Image.LANCZOS)
        rgba = np.asarray(img.convert("RGBA"))
    crop = _crop_alpha(rgba)
    return None if crop is None else _fit(crop)


@lru_cache(maxsize=1)
def _emoji_font() -> ImageFont.FreeTypeFont:
    return ImageFont.truetype(str(EMOJI_FONT), 109)


def render_emoji(codepoint: int) -> np.ndarray | None:
    img = Image.new("RGBA", (160, 160), (0, 0, 0, 0))
    ImageDraw.Draw(img).text((8, 8), chr(codepoint), font=_emoji_font(), embedded_color=True)
    return _crop_alpha(np.asarray(img))


PROCEDURAL_SHAPES = ("disk", "ring", "square", "triangle", "star", "cross", "diamond", "hexagon", "crescent",
                     "arrow", "heart", "bolt")


def render_procedural(key: str) -> np.ndarray:
    """A shape family + colour + pattern, fully determined by ``key`` ("<shape>/<index>[/textured]")."""
    shape, idx, *rest = key.split("/")
    rng = np.random.default_rng(int(hashlib.sha256(key.encode()).hexdigest()[:8], 16))
    s = 128
    mask = Image.new("L", (s, s), 0)
    d = ImageDraw.Draw(mask)
    c, r = s / 2, s / 2 - 4
    poly = lambda n, rot=0.0, rad=None: [(c + (rad or r) * np.cos(rot + 2 * np.pi * i / n),  # noqa: E731
                                          c + (rad or r) * np.sin(rot + 2 * np.pi * i / n)) for i in range(n)]
    if shape == "disk":
        d.ellipse([4, 4, s - 4, s - 4], fill=255)
    elif shape == "ring":
        d.ellipse([4, 4, s - 4, s - 4], fill=255)
        d.ellipse([36, 36, s - 36, s - 36], fill=0)
    elif shape == "square":
        d.rectangle([12, 12, s - 12, s - 12], fill=255)
    elif shape == "triangle":
        d.polygon(poly(3, -np.pi / 2), fill=255)
    elif shape == "star":
        d.polygon([(c + (r if i % 2 == 0 else r * 0.45) * np.sin(i * np.pi / 5),
                    c - (r if i % 2 == 0 else r * 0.45) * np.cos(i * np.pi / 5)) for i in range(10)], fill=255)
    elif shape == "cross":
        d.rectangle([c - 18, 4, c + 18, s - 4], fill=255)
        d.rectangle([4, c - 18, s - 4, c + 18], fill=255)
    elif shape == "diamond":
        d.polygon(poly(4), fill=255)
    elif shape == "hexagon":
        d.polygon(poly(6), fill=255)
    elif shape == "crescent":
        d.ellipse([4, 4, s - 4, s - 4], fill=255)
        d.ellipse([34, 0, s + 20, s - 10], fill=0)
    elif shape == "arrow":
        d.polygon([(8, c - 14), (c, c - 14), (c, 10), (s - 6, c), (c, s - 10), (c, c + 14), (8, c + 14)], fill=255)
    elif shape == "heart":
        d.ellipse([8, 16, c + 4, c + 16], fill=255)
        d.ellipse([c - 4, 16, s - 8, c + 16], fill=255)
        d.polygon([(10, c + 2), (s - 10, c + 2), (c, s - 6)], fill=255)
    else:  # bolt
        d.polygon([(c + 10, 4), (24, c + 8), (c, c + 8), (c - 12, s - 4), (s - 24, c - 8), (c + 2, c - 8)], fill=255)
    if rest:  # textured ("photo" domain): a crop of a bundled photograph fills the shape
        tex = _skimage_photo(int(rng.integers(1 << 30)))
        y, x = rng.integers(0, tex.shape[0] - s), rng.integers(0, tex.shape[1] - s)
        rgb = tex[y: y + s, x: x + s]
    else:  # flat drawing: two colours in stripes or dots
        c1, c2 = rng.integers(0, 256, 3), rng.integers(0, 256, 3)
        yy, xx = np.mgrid[0:s, 0:s]
        pattern = (((xx + yy) // int(rng.integers(8, 24))) % 2 == 0) if rng.random() < 0.5 else \
            ((xx // 16 + yy // 16) % 2 == 0)
        rgb = np.where(pattern[..., None], c1, c2).astype(np.uint8)
    rgba = np.dstack([rgb, np.asarray(mask)])
    edge = np.asarray(mask.filter(__import__("PIL.ImageFilter", fromlist=["FIND_EDGES"]).FIND_EDGES)) > 0
    rgba[edge, :3] = rgba[edge, :3] // 3  # a dark outline, like a drawing
    return _crop_alpha(rgba)


SKIMAGE_PHOTOS = ("astronaut", "coffee", "chelsea", "rocket", "motorcycle_left", "hubble_deep_field", "retina")
SKIMAGE_TEXTURES = ("brick", "grass", "gravel")


@lru_cache(maxsize=16)
def _skimage_image(name: str) -> np.ndarray:
    try:
        import skimage.io
    except ImportError as e:
        raise ImportError("the synthetic benchmark uses scikit-image's bundled photos: pip install 'airdet[bench]'") from e

    folder = Path(__import__("skimage.data", fromlist=["__file__"]).__file__).parent
    path = next(p for p in folder.iterdir() if p.stem == name)
    img = skimage.io.imread(path)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3]
    if img.dtype != np.uint8:
        img = (255 * (img.astype(np.float64) / max(float(img.max()), 1.0))).astype(np.uint8)
    return img


def _skimage_photo(i: int) -> np.ndarray:
    img = _skimage_image(SKIMAGE_PHOTOS[i % len(SKIMAGE_PHOTOS)])
    return img if min(img.shape[:2]) > 140 else np.asarray(Image.fromarray(img).resize((512, 512)))


def skimage_backgrounds() -> list[tuple[str, str]]:
    """(kind, name) of the bundled scikit-image pictures usable as backgrounds."""
    return [("skimage", n) for n in SKIMAGE_PHOTOS + SKIMAGE_TEXTURES]


def photo_backgrounds(root: Path) -> list[tuple[str, str]]:
    """The photographs under ``root`` usable as backgrounds: .jpg/.png/.webp over 50 kB (smaller ones are icons)."""
    if not root.is_dir():
        return []
    return [("file", str(p)) for p in sorted(root.rglob("*"))
            if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".webp") and p.stat().st_size > 50_000]


def wallpaper_backgrounds() -> list[tuple[str, str]]:
    return [b for root in WALLPAPER_DIRS for b in photo_backgrounds(root)]


@lru_cache(maxsize=64)
def load_background(kind: str, name: str, max_side: int = 1280) -> np.ndarray:
    if kind == "skimage":
        img = _skimage_image(name)
        pil = Image.fromarray(img)
    else:
        with _trusted_source_images(), Image.open(name) as img:
            pil = img.convert("RGB")
    pil.thumbnail((max_side, max_side), Image.LANCZOS)
    if min(pil.size) < 256:
        pil = pil.resize((max(256, pil.width * 256 // min(pil.size)), max(256, pil.height * 256 // min(pil.size))))
    return np.asarray(pil)


def discover_objects(preset: str, report: SourceReport, limit_per_source: int | None = None) -> list[ObjectAsset]:
    """All usable objects of a preset, in a fixed (sorted) order."""
    assets: list[ObjectAsset] = []
    if preset == "tiny":
        for shape in PROCEDURAL_SHAPES:
            for i in range(4):
                assets.append(ObjectAsset("procedural", shape, f"{shape}/{i}", "drawing"))
                assets.append(ObjectAsset("procedural", f"{shape}-photo", f"{shape}/{i}/textured", "photo"))
        report.found["procedural"] = report.kept["procedural"] = len(assets)
        return assets
    # the wallpapers too: without them the scenes' backgrounds differ, and so every figure measured on the build
    missing = [str(p) for p in (OPENCLIPART, TUXPAINT, EMOJI_FONT, *WALLPAPER_DIRS) if not p.exists()]
    if missing:
        raise FileNotFoundError(
            f"the default benchmark needs Debian packages that are not installed ({', '.join(missing)}): "
            f"sudo apt-get install -y --no-install-recommends {' '.join(DEBIAN_PACKAGES)}")
    for source, root, domain in (("clipart", OPENCLIPART, "drawing"), ("photo", TUXPAINT, "photo")):
        files = sorted(root.rglob("*.png"))[:limit_per_source]
        report.found[source] = len(files)
        for p in files:
            if p.stat().st_size > 8_000_000:
                report.filtered["oversized file (> 8 MB)"] += 1
                continue
            assets.append(ObjectAsset(source, str(p.parent.relative_to(root)), str(p.relative_to(root)), domain,
                                      str(p)))
            report.kept[source] += 1
    codepoints = [cp for cp in range(0x1F300, 0x1FAFF) if unicodedata.category(chr(cp)) == "So"][:limit_per_source]
    report.found["emoji"] = len(codepoints)
    for cp in codepoints:
        assets.append(ObjectAsset("emoji", f"block-{cp // 64 * 64:X}", f"{cp:X}", "drawing"))
        report.kept["emoji"] += 1
    return assets


def load_asset(asset: ObjectAsset) -> np.ndarray | None:
    """The asset's RGBA cut-out (cached)."""
    return _load_asset_cached(asset)


@lru_cache(maxsize=4096)
def _load_asset_cached(asset: ObjectAsset) -> np.ndarray | None:
    if asset.source == "procedural":
        return render_procedural(asset.key)
    if asset.source == "emoji":
        return render_emoji(int(asset.key, 16))
    try:
        return load_file_cutout(asset.path)
    except (OSError, ValueError):
        return None


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
