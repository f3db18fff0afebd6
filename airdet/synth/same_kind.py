"""Same-kind test splits: instance classes several to a category (four fish, four birds, four plants ... each fish
its own class), as an operator registers two people or two helmets apart. The stored instance splits draw their
20 classes from 15-17 folders, so two classes of one kind compete for a box there rarely; here every class has
same-kind rivals, and the boxes a class takes from its rivals are false positives the metrics see.

``build_same_kind`` takes the category splits' members (novel objects never trained on; the category splits'
classes, each one kind), ``PER_KIND`` per category, renders ``samekind_<domain>_instance/test`` and ``supports``
with the benchmark's rules (its own random streams), and records ``same_kind_splits.json``. Nothing that exists is
rewritten and the benchmark's hash does not change: training never reads these splits.

    airdet bench same-kind --bench ~/.cache/airdet/synth_default_val
"""
from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

from .build import PRESETS, BenchClass, built_splits, installed_assets, render_split, write_record

SAME_KIND_FILE = "same_kind_splits.json"
OF = {"samekind_indomain_instance": "indomain_category", "samekind_crossdomain_instance": "crossdomain_category"}
PER_KIND = 4  # instance classes per category
MAX_CLASSES = 20  # per split, as the stored instance splits


def same_kind_classes(categories: list[dict], per_kind: int = PER_KIND, max_classes: int = MAX_CLASSES
                      ) -> list[BenchClass]:
    """Instance classes from the members of ``categories`` (splits.json's category classes): the first
    ``per_kind`` query members of each (sorted, for a build that does not depend on the order stored), until
    ``max_classes``; a category with fewer than 2 members gives none (no rival of its kind)."""
    classes: list[BenchClass] = []
    for c in categories:
        members = sorted(c["query_assets"])[:per_kind]
        if len(members) < 2:
            continue
        for name in members[: max_classes - len(classes)]:
            classes.append(BenchClass(len(classes) + 1, name, "instance", [name], [name]))
    return classes


def build_same_kind(bench_dir: str | Path, progress: bool = True) -> dict:
    """Render the same-kind splits into ``bench_dir``. Returns what was written (also ``same_kind_splits.json``,
    which names each class's kind).

    Raises:
        FileNotFoundError: no ``splits.json`` (not a built benchmark), or the sources it was built from are not
            installed.
        FileExistsError: the splits are built (delete ``same_kind_splits.json`` and the samekind_* folders to rebuild).
        ValueError: a category split gives fewer than two classes.
    """
    bench = Path(bench_dir)
    meta = built_splits(bench, SAME_KIND_FILE, "the same-kind splits are built")
    t0 = time.perf_counter()
    p = PRESETS[meta["preset"]]
    plans = {split: same_kind_classes(meta["novel"][of]) for split, of in OF.items()}
    for split, classes in plans.items():
        if len(classes) < 2:
            raise ValueError(f"{split}: {len(classes)} classes from {OF[split]}; the benchmark's categories are "
                             "too small")
    wanted = {n for classes in plans.values() for c in classes for n in c.query_assets}
    assets = installed_assets(meta, wanted, "the classes'")
    backgrounds = [tuple(b) for b in meta["backgrounds"]]
    stats: dict = {"splits": {}, "size_histogram": Counter(), "objects_per_scene": Counter()}
    files: dict[str, str] = {}
    kinds: dict[str, dict[str, str]] = {}
    for i, (split, classes) in enumerate(plans.items()):
        render_split(bench, split, classes, assets, meta["base"], backgrounds, p, meta["seed"], stats, progress,
                     files, split_index=300 + i)
        kinds[split] = {c.name: assets[c.name].group for c in classes}
    record = {"splits": list(plans), "per_kind": PER_KIND, "kinds": kinds, "stats": stats, "files": files,
              "build_seconds": round(time.perf_counter() - t0, 1)}
    return write_record(bench / SAME_KIND_FILE, record)
