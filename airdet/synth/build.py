"""`airdet bench build`: the synthetic few-shot benchmark, reproducible to the byte from a preset and a seed.

Layout of the output folder:
    manifest.json                    generator version, seed, package versions, SHA-256 of every source and output file
    splits.json                      base / novel classes and their assets (read by on-the-fly training)
    stats.json, stats.md             classes, instances, size histogram, objects per scene, source filter report
    contact_sheet.jpg                sample test scenes with their boxes
    <split>/test/instances.json      COCO-format test scenes (+ JPEGs) for each novel split
    <split>/supports/instances.json  the split's support pool: one object per image, one box
Splits: indomain_instance, indomain_category (held-out drawings and emoji), crossdomain_instance,
crossdomain_category (photographs; training never sees a photograph).
"""
from __future__ import annotations

import hashlib
import io
import json
import subprocess
import time
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from ..images import atomic_write_bytes
from .scenes import compose
from .sources import (
    DEBIAN_PACKAGES,
    EMOJI_FONT,
    ObjectAsset,
    SourceReport,
    check_cutout,
    discover_objects,
    file_sha256,
    load_asset,
    skimage_backgrounds,
    wallpaper_backgrounds,
)

GENERATOR_VERSION = "1.0"
SPLITS = ("indomain_instance", "indomain_category", "crossdomain_instance", "crossdomain_category")


@dataclass
class BenchPreset:
    scene_size: tuple[int, int]  # (h, w)
    test_scenes: int  # per split
    support_renders: int  # support images per class
    instance_classes: int  # per instance-level split
    category_classes: int  # per category-level split
    max_objects: int
    min_category_members: int
    novel_group_fraction: float = 0.2


PRESETS = {
    "tiny": BenchPreset((240, 320), 16, 6, 4, 3, 4, 4, novel_group_fraction=0.5),
    "default": BenchPreset((480, 640), 150, 10, 20, 10, 8, 6),
}


@dataclass
class BenchClass:
    id: int
    name: str
    level: str  # instance | category
    query_assets: list[str]  # asset names rendered in test scenes
    support_assets: list[str]  # asset names rendered as supports (other members at category level)


def filter_assets(assets: list[ObjectAsset], report: SourceReport, progress: bool) -> list[ObjectAsset]:
    """Load every asset once; keep usable cut-outs, and only real photographs in the photo domain."""
    from tqdm import tqdm

    kept = []
    for a in tqdm(assets, desc="checking sources", disable=not progress, leave=False):
        rgba = load_asset(a)
        if not check_cutout(rgba, report.filtered, require_transparency=a.source != "procedural"):
            report.kept[a.source] -= 1
            continue
        if a.source == "photo":
            opaque = rgba[rgba[..., 3] > 200][:, :3]
            colours = len(np.unique(opaque // 4, axis=0)) if len(opaque) else 0
            if colours < 1500:  # tuxpaint also has flat drawings; the photo domain keeps photographs only
                report.filtered["tuxpaint stamp that is a drawing, not a photograph"] += 1
                report.kept[a.source] -= 1
                continue
        kept.append(a)
    return kept


def make_splits(assets: list[ObjectAsset], p: BenchPreset, seed: int) -> tuple[dict[str, list[BenchClass]], list[str]]:
    """Disjoint base and novel sets: by group for drawings (held-out folders), photographs novel only."""
    rng = np.random.default_rng([seed, 1])
    groups: dict[tuple[str, str], list[ObjectAsset]] = defaultdict(list)
    for a in assets:
        groups[(a.domain, f"{a.source}/{a.group}")].append(a)
    drawing = sorted(g for g in groups if g[0] == "drawing")
    photo = sorted(g for g in groups if g[0] == "photo")
    order = [drawing[i] for i in rng.permutation(len(drawing))]
    n_novel = max(2, int(round(p.novel_group_fraction * len(order))))
    novel_drawing, base_groups = order[:n_novel], order[n_novel:]
    splits: dict[str, list[BenchClass]] = {}
    for prefix, pool in (("indomain", novel_drawing), ("crossdomain", [photo[i] for i in rng.permutation(len(photo))])):
        big = [g for g in pool if len(groups[g]) >= p.min_category_members][: p.category_classes]
        cats = []
        for g in big:
            members = sorted(a.name for a in groups[g])
            perm = [members[i] for i in rng.permutation(len(members))]
            half = len(perm) // 2  # queries and supports use different members of the category
            cats.append(BenchClass(len(cats) + 1, g[1], "category", perm[:half], perm[half:]))
        rest = [a.name for g in pool if g not in big for a in groups[g]]
        picks = [rest[i] for i in rng.permutation(len(rest))[: p.instance_classes]]
        inst = [BenchClass(i + 1, name, "instance", [name], [name]) for i, name in enumerate(picks)]
        splits[f"{prefix}_category"], splits[f"{prefix}_instance"] = cats, inst
    base = sorted(a.name for g in base_groups for a in groups[g])
    return splits, base


def write_record(path: Path, record: dict) -> dict:
    """A build's record as JSON, written atomically (``Counter`` values as plain dicts); returns the record with
    the file's SHA-256."""
    record = {k: (dict(v) if isinstance(v, Counter) else v) for k, v in record.items()}
    if isinstance(record.get("stats"), dict):
        record["stats"] = {k: (dict(v) if isinstance(v, Counter) else v) for k, v in record["stats"].items()}
    blob = json.dumps(record, indent=1).encode()
    atomic_write_bytes(path, blob)
    return {**record, "sha256": hashlib.sha256(blob).hexdigest()}


def built_splits(bench: Path, record: str, done: str) -> dict:
    """``splits.json`` of the benchmark built at ``bench``, for an addition recorded in ``bench / record``.

    Raises:
        FileNotFoundError: no ``splits.json`` (not a built benchmark).
        FileExistsError: ``record`` exists (``done`` says what is there, e.g. "the near splits are built").
    """
    if not (bench / "splits.json").is_file():
        raise FileNotFoundError(f"{bench} is not a built benchmark (no splits.json)")
    if (bench / record).exists():
        raise FileExistsError(f"{bench / record} exists; {done}")
    return json.loads((bench / "splits.json").read_text())


def installed_assets(meta: dict, wanted: set[str], whose: str) -> dict[str, ObjectAsset]:
    """The benchmark's base assets and the ``wanted`` novel ones (names in ``splits.json``), as the installed
    sources hold them. FileNotFoundError naming the first missing one (``whose`` objects, e.g. "the classes'")."""
    found = {a.name: a for a in discover_objects(meta["preset"], SourceReport()) if a.name in wanted}
    missing = sorted(wanted - set(found))
    if missing:
        raise FileNotFoundError(f"{len(missing)} of {whose} objects are not in the installed sources (first: "
                                f"{missing[0]}): build on the machine's packages the benchmark was built on")
    return {**{n: ObjectAsset(**a) for n, a in meta["base_assets"].items()}, **found}


def _jpeg(img: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="JPEG", quality=90, optimize=False)
    return buf.getvalue()


def render_split(out: Path, split: str, classes: list[BenchClass], by_name: dict[str, ObjectAsset],
                 distractors: list[str], backgrounds: list, p: BenchPreset, seed: int, stats: dict, progress: bool,
                 files: dict[str, str], split_index: int | None = None, near_prob: float = 0.0,
                 parts: tuple[str, ...] = ("test", "supports")) -> None:
    """Render one split's test scenes and support images (``split_index`` seeds its random streams; default its
    position in SPLITS, so the stored test sets never depend on what else is rendered); ``near_prob``: the share
    of test-scene objects drawn near the camera, filling and leaving the frame (``compose``); ``parts``: which of
    the two to render."""
    from tqdm import tqdm

    index = SPLITS.index(split) if split_index is None else split_index

    h, w = p.scene_size
    cats = [{"id": c.id, "name": c.name, "level": c.level} for c in classes]
    for part in parts:
        images, anns = [], []
        n = p.test_scenes if part == "test" else p.support_renders * len(classes)
        for i in tqdm(range(n), desc=f"{split}/{part}", disable=not progress, leave=False):
            rng = np.random.default_rng([seed, index, 0 if part == "test" else 1, i])
            if part == "test":
                present = rng.choice(len(classes), size=int(rng.integers(1, min(3, len(classes)) + 1)), replace=False)
                objs = []
                for ci in present:
                    c = classes[ci]
                    for _ in range(int(rng.integers(1, 3))):
                        objs.append((by_name[c.query_assets[int(rng.integers(len(c.query_assets)))]], c.id))
                for _ in range(int(rng.integers(0, max(1, p.max_objects - len(objs)) + 1))):
                    objs.append((by_name[distractors[int(rng.integers(len(distractors)))]], -1))
                objs = objs[: p.max_objects]
                objs = [objs[j] for j in rng.permutation(len(objs))]
                scene, placed = compose(rng, objs, backgrounds, h, w, near_prob=near_prob)
            else:
                c = classes[i // p.support_renders]
                asset = by_name[c.support_assets[int(rng.integers(len(c.support_assets)))]]
                scene, placed = compose(rng, [(asset, c.id)], backgrounds, h, w, size_range=(48, 0.6),
                                        occluder_prob=0.0)
            file_name = f"{i:05d}.jpg"
            blob = _jpeg(scene)
            rel = f"{split}/{part}/{file_name}"
            atomic_write_bytes(out / rel, blob)
            files[rel] = hashlib.sha256(blob).hexdigest()
            images.append({"id": i + 1, "file_name": file_name, "width": w, "height": h})
            for obj in placed:
                x1, y1, x2, y2 = obj.box_xyxy
                if obj.label < 0 or x2 <= x1 or y2 <= y1:
                    continue
                crowd = int(obj.visible < 0.3)  # mostly occluded: COCOeval ignores it
                anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": obj.label,
                             "bbox": [x1, y1, x2 - x1, y2 - y1], "area": (x2 - x1) * (y2 - y1), "iscrowd": crowd})
                if part == "test":
                    a = (x2 - x1) * (y2 - y1)
                    stats["size_histogram"]["small (<32^2)" if a < 32 ** 2 else "medium" if a < 96 ** 2
                                            else "large (>96^2)"] += 1
            if part == "test":
                stats["objects_per_scene"][len(placed)] += 1
        rel = f"{split}/{part}/instances.json"
        blob = json.dumps({"images": images, "annotations": anns, "categories": cats}, indent=1).encode()
        atomic_write_bytes(out / rel, blob)
        files[rel] = hashlib.sha256(blob).hexdigest()
        stats["splits"].setdefault(split, {})[part] = {"images": len(images), "boxes": len(anns),
                                                       "crowd": sum(a["iscrowd"] for a in anns)}


def contact_sheet(out: Path, split: str, n: int = 12, cols: int = 4, thumb: int = 240) -> Path:
    data = json.loads((out / split / "test" / "instances.json").read_text())
    names = {c["id"]: c["name"][-18:] for c in data["categories"]}
    tiles = []
    for img in data["images"][:n]:
        pil = Image.open(out / split / "test" / img["file_name"]).convert("RGB")
        d = ImageDraw.Draw(pil)
        for a in data["annotations"]:
            if a["image_id"] == img["id"]:
                x, y, w, h = a["bbox"]
                d.rectangle([x, y, x + w, y + h], outline=(255, 64, 64) if not a["iscrowd"] else (128, 128, 128),
                            width=2)
                d.text((x + 2, y + 2), names[a["category_id"]], fill=(255, 255, 0))
        pil.thumbnail((thumb, thumb))
        tiles.append(pil)
    tw, th = tiles[0].size
    rows = (len(tiles) + cols - 1) // cols
    sheet = Image.new("RGB", (cols * tw, rows * th), (30, 30, 30))
    for i, t in enumerate(tiles):
        sheet.paste(t, ((i % cols) * tw, (i // cols) * th))
    path = out / "contact_sheet.jpg"
    sheet.save(path, quality=85)
    return path


def package_versions() -> dict[str, str]:
    out = {}
    for pkg in DEBIAN_PACKAGES:
        r = subprocess.run(["dpkg-query", "-W", "-f=${Version}", pkg], capture_output=True, text=True)
        out[pkg] = r.stdout.strip() if r.returncode == 0 else "not installed"
    import cv2
    import PIL
    import skimage

    out.update({"python:numpy": np.__version__, "python:pillow": PIL.__version__, "python:opencv": cv2.__version__,
                "python:scikit-image": skimage.__version__})
    return out


def build(preset: str = "tiny", out_dir: str | Path = "data/synth", seed: int = 0, progress: bool = True,
          limit_per_source: int | None = None) -> dict:
    """Build the benchmark; returns the manifest. The same preset, seed and packages give the same bytes."""
    if preset not in PRESETS:
        raise ValueError(f"unknown benchmark preset {preset!r}; choose from {sorted(PRESETS)}")
    p = PRESETS[preset]
    out = Path(out_dir)
    t0 = time.perf_counter()
    report = SourceReport()
    assets = filter_assets(discover_objects(preset, report, limit_per_source), report, progress)
    by_name = {a.name: a for a in assets}
    backgrounds = skimage_backgrounds() + ([] if preset == "tiny" else wallpaper_backgrounds())
    splits, base = make_splits(assets, p, seed)
    for split in SPLITS:
        if len(splits[split]) < 2:
            raise ValueError(f"split {split} has {len(splits[split])} classes; the sources are too few")
    stats: dict = {"splits": {}, "size_histogram": Counter(), "objects_per_scene": Counter(),
                   "sources": report.lines(), "base_classes": len(base),
                   "novel_classes": {s: len(c) for s, c in splits.items()}}
    files: dict[str, str] = {}
    for split in SPLITS:
        render_split(out, split, splits[split], by_name, base, backgrounds, p, seed, stats, progress, files)
    splits_blob = json.dumps({"preset": preset, "seed": seed, "base": base,
                              "base_assets": {n: asdict(by_name[n]) for n in base},
                              "novel": {s: [asdict(c) for c in cs] for s, cs in splits.items()},
                              "backgrounds": backgrounds, "scene_size": p.scene_size}, indent=1).encode()
    atomic_write_bytes(out / "splits.json", splits_blob)
    files["splits.json"] = hashlib.sha256(splits_blob).hexdigest()
    sources = {a.name: (file_sha256(a.path) if a.path else
                        hashlib.sha256(np.ascontiguousarray(load_asset(a)).tobytes()).hexdigest()) for a in assets}
    if preset != "tiny" and EMOJI_FONT.exists():
        sources["font:NotoColorEmoji.ttf"] = file_sha256(EMOJI_FONT)
    bg_hashes = {name: file_sha256(name) for kind, name in backgrounds if kind == "file"}
    elapsed = time.perf_counter() - t0
    stats_json = {k: (dict(v) if isinstance(v, Counter) else v) for k, v in stats.items()}
    atomic_write_bytes(out / "stats.json", json.dumps(stats_json, indent=1, default=str).encode())
    atomic_write_bytes(out / "stats.md", stats_markdown(stats_json, preset, seed).encode())
    contact_sheet(out, "indomain_instance")
    size_mb = sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 2 ** 20
    manifest = {"generator_version": GENERATOR_VERSION, "preset": preset, "seed": seed,
                "packages": package_versions(), "sources": sources, "backgrounds": bg_hashes, "files": files,
                "build_seconds": round(elapsed, 1), "size_mb": round(size_mb, 1)}
    # Timing and size vary between runs; "files" is what must be identical for the same seed.
    atomic_write_bytes(out / "manifest.json", json.dumps(manifest, indent=1, sort_keys=True).encode())
    return manifest


def stats_markdown(stats: dict, preset: str, seed: int) -> str:
    lines = [f"# Synthetic benchmark `{preset}` (seed {seed})", "", f"Base classes (training): {stats['base_classes']}", "",
             "| split | classes | test images | test boxes (crowd) | support images |", "|---|---|---|---|---|"]
    for s, v in stats["splits"].items():
        lines.append(f"| {s} | {stats['novel_classes'][s]} | {v['test']['images']} | {v['test']['boxes']} "
                     f"({v['test']['crowd']}) | {v['supports']['images']} |")
    lines += ["", "Object sizes in test scenes: " + ", ".join(f"{k}: {n}" for k, n in stats["size_histogram"].items()),
              "", "Objects per test scene: " + ", ".join(f"{k}: {n}" for k, n in sorted(stats["objects_per_scene"].items(),
                                                                                       key=lambda kv: int(kv[0]))),
              "", "Sources:", "", *[f"    {ln}" for ln in stats["sources"]]]
    return "\n".join(lines) + "\n"
