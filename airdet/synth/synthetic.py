"""Training episodes rendered on the fly from the benchmark's base classes: new scenes at every draw, no disk.

Returns the same episode dicts as ``airdet.data.episodes.EpisodeDataset``, so the sampler, collate function and
trainer are shared. A base class is one object (instance level); supports are independent renderings of it.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ..images import support_tensors
from .scenes import compose
from .sources import ObjectAsset


class SyntheticEpisodes(Dataset):
    """2-way (N-way) K-shot episodes over the base classes listed in ``splits.json`` of a built benchmark (less
    those a validation split holds out, plus the photographic base classes of ``photo_base.json`` where present).

    Args:
        bench_dir: output folder of ``airdet bench build`` (only splits.json is read; sources come from the
            installed packages, as the build used them).
        shots, ways: K and N.
        support_size, context: support crop parameters.
        seed: base seed; an episode is fixed by (seed, draw id).
        repeats: records per base class (the sampler's notion of one pass over the data).
        scene_size: (h, w) of query scenes; default: the benchmark's.
        near_fraction, near_support_fraction: the share of query objects and of support shots drawn near the camera
            (``compose``'s ``near_prob``; query objects are cut by the frame, supports kept whole).
    """

    def __init__(self, bench_dir: str | Path, shots: int = 10, ways: int = 2, support_size: int = 320,
                 context: int = 16, seed: int = 0, repeats: int = 10, scene_size: tuple[int, int] | None = None,
                 near_fraction: float = 0.0, near_support_fraction: float = 0.0) -> None:
        meta = json.loads((Path(bench_dir) / "splits.json").read_text())
        from .photo_base import photo_base_assets
        from .validation import held_out_classes

        # classes held out for the validation split (airdet bench validation) are never trained on
        self.held_out = held_out_classes(bench_dir)
        self.assets = [ObjectAsset(**meta["base_assets"][n]) for n in meta["base"] if n not in self.held_out]
        # photographic base classes (airdet bench photo-base) come last, so the drawings keep their indices
        photos = photo_base_assets(bench_dir)
        self.photo_classes = list(range(len(self.assets), len(self.assets) + len(photos)))
        self.assets += photos
        if len(self.assets) < ways:
            raise ValueError(f"{bench_dir}: {len(self.assets)} base classes, fewer than ways={ways}")
        self.backgrounds = [tuple(b) for b in meta["backgrounds"]]
        self.scene_size = tuple(scene_size or meta["scene_size"])
        self.shots, self.ways, self.support_size, self.context = shots, ways, support_size, context
        self.seed, self.repeats = seed, repeats
        self.near_fraction, self.near_support_fraction = near_fraction, near_support_fraction
        self.records = list(range(len(self.assets) * repeats))  # the sampler only needs the count
        self.dropped = 0

    def __len__(self) -> int:
        return len(self.records)

    def render_supports(self, cls: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        shots = []
        for _ in range(self.shots):
            scene, placed = compose(rng, [(self.assets[cls], 0)], self.backgrounds, *self.scene_size,
                                    size_range=(48, 0.6), occluder_prob=0.0, near_prob=self.near_support_fraction,
                                    cut=False)
            shots.append((scene, placed[0].box_xyxy))
        return support_tensors(shots, self.support_size, self.context)

    def query_scene(self, index: int, rng: np.random.Generator) -> tuple[np.ndarray, list, int, list[int]]:
        """The query of an episode: (scene [H, W, 3] uint8, boxes of its class, the class, the negative classes)."""
        n = len(self.assets)
        positive = index % n
        others = [c for c in rng.permutation(n).tolist() if c != positive]
        negatives, distractors = others[: self.ways - 1], others[self.ways - 1:]
        objs = [(self.assets[positive], 1) for _ in range(int(rng.integers(1, 3)))]
        objs += [(self.assets[c], -1) for c in distractors[: int(rng.integers(0, 4))]]
        objs = [objs[i] for i in rng.permutation(len(objs))]
        scene, placed = compose(rng, objs, self.backgrounds, *self.scene_size, near_prob=self.near_fraction)
        boxes = [o.box_xyxy for o in placed if o.label == 1 and o.visible >= 0.3]
        return scene, boxes, positive, negatives

    def __getitem__(self, item: tuple[int, int]) -> dict:
        index, draw = item
        rng = np.random.default_rng([self.seed, draw])
        scene, boxes, positive, negatives = self.query_scene(index, rng)
        crops, crop_boxes = zip(*(self.render_supports(c, rng) for c in [positive, *negatives]))
        return {"image": torch.from_numpy(scene).permute(2, 0, 1), "image_id": -1,
                "boxes": torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4),
                "category_ids": [positive, *negatives], "support_crops": torch.stack(crops),
                "support_boxes": torch.stack(crop_boxes), "draw": draw}
