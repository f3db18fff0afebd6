"""Photographic base classes: the benchmark's unused photographs added to training, test sets untouched.

The default benchmark's base classes are all drawings and emoji, while a robot's camera and the cross-domain test
sets show photographs (`docs/benchmarks/scene_mix.md`). Of the 224 photographs the sources keep, the novel splits
use 123; ``build_photo_base`` makes base classes of the rest, leaving out every photograph from a folder that any
cross-domain test class comes from (a category class is a folder; an instance class's folder holds its near kin,
such as other birds), and writes ``photo_base.json`` beside ``splits.json``. Nothing that exists is rewritten;
training on the benchmark (``SyntheticEpisodes``) then draws from the drawings and these photographs, and a feature
cache holds every one of them (they are few: a random draw would cache about one in ten).

    airdet bench photo-base --bench ~/.cache/airdet/synth_photo_val

With photographic base classes the cross-domain split no longer means "a domain training never saw": its classes
stay novel, its domain does not. Results on such a benchmark say so.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

from .sources import ObjectAsset, SourceReport, discover_objects

PHOTO_BASE_FILE = "photo_base.json"


def photo_base_assets(bench_dir: str | Path) -> list[ObjectAsset]:
    """The photographic base classes a benchmark adds to training, in their stored order (empty without them)."""
    path = Path(bench_dir) / PHOTO_BASE_FILE
    if not path.is_file():
        return []
    meta = json.loads(path.read_text())
    return [ObjectAsset(**meta["base_assets"][n]) for n in meta["base"]]


def _novel_assets(novel: dict[str, list[dict]], cross_domain: bool) -> set[str]:
    """Asset names of the (cross-domain) novel classes, queries and supports."""
    return {name for split, classes in novel.items() if split.startswith("crossdomain") or not cross_domain
            for c in classes for name in c["query_assets"] + c["support_assets"]}


def build_photo_base(bench_dir: str | Path, progress: bool = True) -> dict:
    """Write ``photo_base.json``: the benchmark's unused photographs outside the test classes' folders.

    Returns the record written (``base``: asset names; ``excluded``: how many unused photographs were left out and
    why; ``sha256`` of the file).

    Raises:
        FileNotFoundError: no ``splits.json`` (not a built benchmark), or the photographs' Debian package is missing.
        FileExistsError: ``photo_base.json`` is already there.
        ValueError: the benchmark has no photographs to add.
    """
    from .build import built_splits, filter_assets

    bench = Path(bench_dir)
    meta = built_splits(bench, PHOTO_BASE_FILE, "the photographic base classes are added")
    t0 = time.perf_counter()
    report = SourceReport()
    photos = [a for a in discover_objects(meta["preset"], report) if a.domain == "photo"]
    report.kept["photo"] = len(photos)  # the drawings' counts are not checked here
    photos = filter_assets(photos, report, progress)  # the build's filter: photographs, not flat drawings
    used = _novel_assets(meta["novel"], cross_domain=False)
    folders = {a.group for a in photos if a.name in _novel_assets(meta["novel"], cross_domain=True)}
    unused = [a for a in photos if a.name not in used and a.name not in meta["base"]]
    kept = [a for a in unused if a.group not in folders]
    if not kept:
        raise ValueError(f"{bench}: no photograph is left outside the cross-domain test classes' folders")
    record = {"preset": meta["preset"], "base": [a.name for a in kept],
              "base_assets": {a.name: asdict(a) for a in kept},
              "excluded": {"used by a novel split": len(photos) - len(unused),
                           "in a cross-domain test class's folder": len(unused) - len(kept)},
              "test_folders": sorted(folders), "build_seconds": round(time.perf_counter() - t0, 1)}
    from .build import write_record

    return write_record(bench / PHOTO_BASE_FILE, record)
