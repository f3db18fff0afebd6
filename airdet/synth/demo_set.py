"""`airdet bench demo-set`: the small demo set that ships inside the package (``airdet/assets/demo``).

Its classes are the first ``num_classes`` in-domain instance-level novel classes of a built ``default`` benchmark
(taken in the benchmark's order, not chosen by how well a model does on them), so the shipped model never trained
on them. Scenes are rendered exactly like the benchmark's test scenes and supports, with two licence rules: objects
come only from openclipart (public domain) and Noto emoji (Apache-2.0), including the unannotated distractors, and
backgrounds only from scikit-image's public-domain / CC0 pictures. Wallpapers and tuxpaint photographs (GPL) are
never used here.

Layout (both COCO JSON files list the same categories, with readable names):
    supports/instances.json, supports/*.jpg   ``support_renders`` images per class, one object, one box
    queries/instances.json, queries/*.jpg     ``num_queries`` scenes with 1-3 of the classes and distractors
    SOURCES.md                                every object and background used, with its source and licence
"""
from __future__ import annotations

import dataclasses
import json
import shutil
import tempfile
import unicodedata
from collections import Counter
from pathlib import Path

from .build import PRESETS, BenchClass, render_split
from .sources import OPENCLIPART, ObjectAsset

# scikit-image pictures whose licence allows shipping them: astronaut and rocket are public domain (NASA),
# coffee and chelsea CC0 (Rachel Michetti, Stefan van der Walt), brick, grass and gravel CC0 textures.
DEMO_BACKGROUNDS = [("skimage", n) for n in ("astronaut", "coffee", "chelsea", "rocket", "brick", "grass", "gravel")]
LICENSED_SOURCES = {"clipart": "openclipart (Debian openclipart-png), public domain",
                    "emoji": "Noto Color Emoji (Debian fonts-noto-color-emoji), Apache-2.0"}


def readable_name(asset_name: str) -> str:
    """``emoji:1F4D8`` -> ``blue book``; ``clipart:food/galette_01.png`` -> ``galette``."""
    source, key = asset_name.split(":", 1)
    if source == "emoji":
        return unicodedata.name(chr(int(key, 16))).lower()
    stem = Path(key).stem
    parts = [p for p in stem.replace("-", "_").split("_") if p and not p.isdigit()]
    return " ".join(parts) or stem


def build_demo_set(bench_dir: str | Path, out_dir: str | Path, num_classes: int = 5, num_queries: int = 12,
                   support_renders: int = 5, seed: int = 0) -> dict:
    """Render the demo set from a built ``default`` benchmark's splits; returns a summary dict."""
    bench = Path(bench_dir)
    splits_path = bench / "splits.json"
    if not splits_path.is_file():
        raise FileNotFoundError(f"{splits_path} not found: build the benchmark first "
                                f"(airdet bench build --preset default --out {bench})")
    splits = json.loads(splits_path.read_text())
    novel = [c for c in splits["novel"]["indomain_instance"]
             if c["query_assets"][0].split(":", 1)[0] in LICENSED_SOURCES][:num_classes]
    if len(novel) < num_classes:
        raise ValueError(f"only {len(novel)} in-domain instance classes come from licence-safe sources")
    by_name = {n: ObjectAsset(**d) for n, d in splits["base_assets"].items()}
    distractors = [n for n in splits["base"] if by_name[n].source in LICENSED_SOURCES]
    classes = []
    for i, c in enumerate(novel):
        for a in c["query_assets"] + c["support_assets"]:
            src, key = a.split(":", 1)
            by_name[a] = ObjectAsset(src, "", key, "drawing", str(OPENCLIPART / key) if src == "clipart" else "")
        classes.append(BenchClass(i + 1, readable_name(c["name"]), "instance", c["query_assets"],
                                  c["support_assets"]))
    preset = dataclasses.replace(PRESETS["default"], test_scenes=num_queries, support_renders=support_renders)
    stats = {"splits": {}, "size_histogram": Counter(), "objects_per_scene": Counter()}
    files: dict[str, str] = {}
    out = Path(out_dir)
    with tempfile.TemporaryDirectory(dir=out.parent if out.parent.exists() else None) as tmp:
        render_split(Path(tmp), "indomain_instance", classes, by_name, distractors, DEMO_BACKGROUNDS, preset, seed,
                     stats, progress=False, files=files)
        staged = Path(tmp) / "staged"
        staged.mkdir()
        shutil.move(str(Path(tmp) / "indomain_instance" / "test"), staged / "queries")
        shutil.move(str(Path(tmp) / "indomain_instance" / "supports"), staged / "supports")
        (staged / "SOURCES.md").write_text(_sources_markdown(classes, splits_path))
        if out.exists():
            shutil.rmtree(out)
        shutil.move(str(staged), out)  # the old set is replaced only once the new one is complete
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    return {"classes": [c.name for c in classes], "queries": num_queries, "supports": support_renders * len(classes),
            "size_mb": round(size / 2 ** 20, 2), "boxes": stats["splits"]["indomain_instance"]}


def _sources_markdown(classes: list[BenchClass], splits_path: Path) -> str:
    lines = ["# Demo set sources and licences", "",
             "Generated by `airdet bench demo-set` from the `default` synthetic benchmark's splits "
             f"(`{splits_path.name}`, seed {json.loads(splits_path.read_text())['seed']}).", "",
             "| class | asset | source, licence |", "|---|---|---|"]
    for c in classes:
        for a in sorted(set(c.query_assets + c.support_assets)):
            lines.append(f"| {c.name} | `{a}` | {LICENSED_SOURCES[a.split(':', 1)[0]]} |")
    lines += ["", "Unannotated distractor objects are drawn from the benchmark's base classes, restricted to "
              "openclipart (public domain) and Noto emoji (Apache-2.0).",
              "Backgrounds: scikit-image's bundled `astronaut`, `rocket` (public domain, NASA), `coffee`, `chelsea` "
              "(CC0) and the `brick`, `grass`, `gravel` textures (CC0).", ""]
    return "\n".join(lines)
