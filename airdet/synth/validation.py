"""A validation novel split for model selection, carved out of a built benchmark's base classes.

Choosing recipes or checkpoints on the test sets makes every test number optimistic. ``build_validation`` holds out
whole base groups (asset folders, as the in-domain novel split does), renders an instance-level and a
category-level validation split from them exactly like the test splits (same scene sizes, counts and distractor
rules, distractors drawn from the remaining base classes), and writes ``val_splits.json`` naming the held-out
classes. Nothing that exists is rewritten: the test sets stay byte-identical (a test checks the manifest's hashes).
Training on the benchmark then excludes the held-out classes (``SyntheticEpisodes``), so validation classes are
disjoint from training and from test.

    airdet bench validation --bench ~/.cache/airdet/synth_default
"""
from __future__ import annotations

import json
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from .build import PRESETS, BenchClass, built_splits, render_split, write_record
from .sources import ObjectAsset

VAL_SPLITS = ("val_indomain_instance", "val_indomain_category")
VAL_FILE = "val_splits.json"


def held_out_classes(bench_dir: str | Path) -> set[str]:
    """The base classes a validation split holds out of training (empty without one)."""
    path = Path(bench_dir) / VAL_FILE
    return set(json.loads(path.read_text())["held_out_base"]) if path.is_file() else set()


def build_validation(bench_dir: str | Path, seed: int = 0, group_fraction: float = 0.05,
                     progress: bool = True) -> dict:
    """Hold out base groups and render the validation splits into ``bench_dir``. Returns what was written.

    Raises:
        FileNotFoundError: no ``splits.json`` (not a built benchmark).
        FileExistsError: a validation split is already there (delete ``val_splits.json`` and the val_* folders to
            rebuild it).
    """
    bench = Path(bench_dir)
    meta = built_splits(bench, VAL_FILE, "the validation split is built")
    t0 = time.perf_counter()
    p = PRESETS[meta["preset"]]
    assets = {n: ObjectAsset(**meta["base_assets"][n]) for n in meta["base"]}
    groups: dict[str, list[str]] = defaultdict(list)
    for name, a in assets.items():
        groups[f"{a.source}/{a.group}"].append(name)
    order = sorted(groups)
    rng = np.random.default_rng([seed, 2])  # its own stream: the test splits' draws are untouched
    order = [order[i] for i in rng.permutation(len(order))]
    n_val = max(2, int(round(group_fraction * len(order))))
    val_groups = order[:n_val]
    # the first held-out group always feeds the instance split; the others may become category classes
    big = [g for g in val_groups[1:] if len(groups[g]) >= p.min_category_members][: p.category_classes]
    cats = []
    for g in big:
        members = sorted(groups[g])
        perm = [members[i] for i in rng.permutation(len(members))]
        half = len(perm) // 2
        cats.append(BenchClass(len(cats) + 1, g, "category", perm[:half], perm[half:]))
    rest = sorted(n for g in val_groups if g not in big for n in groups[g])
    picks = [rest[i] for i in rng.permutation(len(rest))[: p.instance_classes]]
    inst = [BenchClass(i + 1, name, "instance", [name], [name]) for i, name in enumerate(picks)]
    held_out = sorted(n for g in val_groups for n in groups[g])
    distractors = sorted(set(meta["base"]) - set(held_out))
    backgrounds = [tuple(b) for b in meta["backgrounds"]]
    stats: dict = {"splits": {}, "size_histogram": Counter(), "objects_per_scene": Counter()}
    files: dict[str, str] = {}
    for index, (split, classes) in enumerate(zip(VAL_SPLITS, (inst, cats)), start=100):
        if len(classes) < 2:
            raise ValueError(f"{split}: only {len(classes)} classes in the held-out groups; raise group_fraction")
        render_split(bench, split, classes, assets, distractors, backgrounds, p, meta["seed"], stats, progress,
                     files, split_index=index)
    record = {"seed": seed, "group_fraction": group_fraction, "held_out_groups": sorted(val_groups),
              "held_out_base": held_out, "base_remaining": len(meta["base"]) - len(held_out),
              "splits": {s: [c.__dict__ for c in cs] for s, cs in zip(VAL_SPLITS, (inst, cats))},
              "stats": stats, "files": files, "build_seconds": round(time.perf_counter() - t0, 1)}
    return write_record(bench / VAL_FILE, record)
