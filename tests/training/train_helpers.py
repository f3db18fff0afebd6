"""A tiny training set-up on the generated COCO fixture: base classes star + ring, novel cross."""
from __future__ import annotations

from pathlib import Path

from tests.conftest import TINY
from tests.fixtures import make_coco

TRAIN = [
    "data.novel_classes=[cross]", "data.shots=2", "data.num_workers=0", "data.min_area=0",
    "train.batch_size=2", "train.lr=0.005", "train.warmup_iters=2", "train.steps=[100]", "train.log_period=1",
    "train.checkpoint_period=2", "train.device=cpu",
]


def train_overrides(root: Path, out: Path, max_iter: int = 5, extra: list[str] | None = None) -> list[str]:
    data = root / "data"
    if not (data / "instances.json").is_file():
        make_coco(data, 14, seed=5)
    return TINY + TRAIN + [f"data.train_json={data / 'instances.json'}", f"data.train_images={data / 'images'}",
                           f"train.output_dir={out}", f"train.max_iter={max_iter}"] + (extra or [])
