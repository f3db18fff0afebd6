"""Near test splits: the instance classes' test scenes again, with objects near the camera (filling the frame, cut by
its edges), the split's own support pool. What a robot sees as it drives up to an object, which the stored test
sets never show (every object whole, at most 0.7x the frame's short side).

``build_near`` renders ``near_<split>/test`` for each instance split from its classes (their query assets, the
same distractor rule and counts, its own random streams) and copies the split's ``supports`` folder beside it, so
the supports are byte for byte the split's. Nothing that exists is rewritten, and the benchmark's hash (what
training and the feature caches are keyed on) does not change: training never reads these splits.

    airdet bench near --bench ~/.cache/airdet/synth_default_val
"""
from __future__ import annotations

import shutil
import time
from collections import Counter
from pathlib import Path

from .build import PRESETS, SPLITS, BenchClass, built_splits, installed_assets, render_split, write_record

NEAR_FILE = "near_splits.json"
NEAR_OF = ("indomain_instance", "crossdomain_instance")
NEAR_PROB = 0.6  # the share of a near scene's objects drawn near (the rest as in the stored test sets)


def build_near(bench_dir: str | Path, near_prob: float = NEAR_PROB, progress: bool = True) -> dict:
    """Render the near splits into ``bench_dir``. Returns what was written (also ``near_splits.json``).

    Raises:
        FileNotFoundError: no ``splits.json`` (not a built benchmark).
        FileExistsError: the near splits are built (delete ``near_splits.json`` and the near_* folders to rebuild).
        ValueError: ``near_prob`` outside (0, 1].
    """
    bench = Path(bench_dir)
    meta = built_splits(bench, NEAR_FILE, "the near splits are built")
    if not 0 < near_prob <= 1:
        raise ValueError(f"near_prob must be in (0, 1], got {near_prob}")
    t0 = time.perf_counter()
    p = PRESETS[meta["preset"]]
    # the novel classes' assets as the build found them (splits.json names them; the installed sources hold them)
    wanted = {n for split in NEAR_OF for c in meta["novel"][split] for n in c["query_assets"]}
    assets = installed_assets(meta, wanted, "the test classes'")
    backgrounds = [tuple(b) for b in meta["backgrounds"]]
    stats: dict = {"splits": {}, "size_histogram": Counter(), "objects_per_scene": Counter()}
    files: dict[str, str] = {}
    for split in NEAR_OF:
        classes = [BenchClass(**c) for c in meta["novel"][split]]
        name = f"near_{split}"
        # its own streams (200 + the split's index); the test scenes only, the supports are the split's
        render_split(bench, name, classes, assets, meta["base"], backgrounds, p, meta["seed"], stats, progress,
                     files, split_index=200 + SPLITS.index(split), near_prob=near_prob, parts=("test",))
        shutil.copytree(bench / split / "supports", bench / name / "supports")
    record = {"near_prob": near_prob, "of": list(NEAR_OF), "splits": [f"near_{s}" for s in NEAR_OF],
              "stats": stats, "files": files, "build_seconds": round(time.perf_counter() - t0, 1)}
    return write_record(bench / NEAR_FILE, record)
