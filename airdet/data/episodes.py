"""N-way K-shot contrastive training episodes, resampled at every draw and deterministic for a seed.

A draw is identified by a global counter. The sampler turns the counter into (record index, draw id) for each
rank; the dataset derives all randomness of an episode (flip, supports, negative classes) from (seed, draw id).
So an episode does not depend on the number of DataLoader workers or ranks, a resumed run continues the same
stream from its position, and the same query gets new supports and a new negative class every time it is drawn
(the release fixed them per annotation id).
"""
from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset, Sampler

from ..defaults import SUPPORT_CONTEXT, SUPPORT_SIZE
from ..images import load_image, support_tensors
from ..model.transform import to_unit_float
from .base_set import QueryRecord
from .dataset import DatasetError, DetectionDataset
from .support import SupportPool


class EpisodeSampler(Sampler):
    """Yields (record index, draw id) for one rank: draw d goes to rank d % world_size.

    Records are visited in a fresh permutation every pass over the data (seeded by (seed, pass)).

    Args:
        num_records: number of query records.
        seed: base seed.
        rank, world_size: this process's shard (torch.distributed rank and world size).
        start: the global draw to start from (a resumed run passes its position).
        num_draws: total global draws, or None for an endless stream.
    """

    def __init__(self, num_records: int, seed: int = 0, rank: int = 0, world_size: int = 1, start: int = 0,
                 num_draws: int | None = None) -> None:
        if num_records <= 0:
            raise ValueError("EpisodeSampler needs at least one record")
        if not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} is not in [0, {world_size})")
        self.num_records, self.seed, self.rank, self.world_size = num_records, seed, rank, world_size
        self.start, self.num_draws = start, num_draws
        self._perm_pass, self._perm = -1, np.arange(0)

    def record_of(self, draw: int) -> int:
        p, i = divmod(draw, self.num_records)
        if p != self._perm_pass:
            self._perm_pass, self._perm = p, np.random.default_rng([self.seed, p]).permutation(self.num_records)
        return int(self._perm[i])

    def __iter__(self) -> Iterator[tuple[int, int]]:
        d = self.start + (self.rank - self.start) % self.world_size
        while self.num_draws is None or d < self.num_draws:
            yield self.record_of(d), d
            d += self.world_size

    def __len__(self) -> int:
        if self.num_draws is None:
            raise TypeError("an endless EpisodeSampler has no length")
        return len(range(self.start + (self.rank - self.start) % self.world_size, self.num_draws, self.world_size))


class EpisodeDataset(Dataset):
    """Builds the episode of a (record index, draw id) pair.

    Each episode: the query image (randomly flipped) with the boxes of its class; K supports of that class from
    other images; and K supports of each of ``ways - 1`` negative classes absent from the query image.

    Args:
        dataset: images and annotations (supports come from it too).
        records: the training queries (see ``prepare_base_set``).
        pool: support candidates of the base classes.
        shots: K.
        ways: classes per episode (2 = the paper's contrastive training).
        support_size, context: support crop parameters.
        seed: base seed of all episode randomness.
        flip: horizontal-flip augmentation of the query.
        self_support: let a query's own image provide supports too (fine-tuning on K shots, where the K images
            are all there is); base training keeps it False.
    """

    def __init__(self, dataset: DetectionDataset, records: list[QueryRecord], pool: SupportPool, shots: int = 10,
                 ways: int = 2, support_size: int = SUPPORT_SIZE, context: int = SUPPORT_CONTEXT, seed: int = 0, flip: bool = True,
                 self_support: bool = False) -> None:
        if ways < 2:
            raise ValueError("contrastive episodes need ways >= 2 (the class plus at least one negative)")
        self.dataset, self.records, self.pool = dataset, records, pool
        self.shots, self.ways, self.support_size, self.context = shots, ways, support_size, context
        self.seed, self.flip, self.self_support = seed, flip, self_support
        self.classes = sorted(pool.candidates)
        # A query needs its own class's K supports from other images and ways-1 classes absent from it; records
        # that cannot have both are dropped here (and counted) rather than failing mid-training.
        usable = [r for r in records if self._has_supports(r)]
        self.dropped = len(records) - len(usable)
        self.records = usable

    def _has_supports(self, record: QueryRecord) -> bool:
        excl = self._excluded(record)
        own = {s.image_id for s in self.pool.candidates.get(record.category_id, [])} - excl
        if len(own) < self.shots:
            return False
        present = {a.category_id for a in self.dataset.annotations_of_image(record.image_id)}
        negatives = [c for c in self.classes if c not in present
                     and len({s.image_id for s in self.pool.candidates[c]} - excl) >= self.shots]
        return len(negatives) >= self.ways - 1

    def _excluded(self, record: QueryRecord) -> set[int]:
        return set() if self.self_support else {record.image_id}

    def __len__(self) -> int:
        return len(self.records)

    def negative_classes(self, record: QueryRecord, rng: np.random.Generator) -> list[int]:
        present = {a.category_id for a in self.dataset.annotations_of_image(record.image_id)}
        options = [c for c in self.classes if c not in present
                   and len({s.image_id for s in self.pool.candidates[c]} - self._excluded(record)) >= self.shots]
        if len(options) < self.ways - 1:
            raise DatasetError(f"image {record.image_id}: only {len(options)} classes absent from it have "
                               f"{self.shots} supports; need {self.ways - 1} negatives")
        return [options[i] for i in rng.choice(len(options), size=self.ways - 1, replace=False)]

    def supports(self, category_id: int, record: QueryRecord, rng: np.random.Generator) -> tuple[Tensor, Tensor]:
        shots = self.pool.sample(category_id, self.shots, rng, exclude_images=self._excluded(record))
        return support_tensors([(load_image(self.dataset.image_path(s.image_id), what=f"support image {s.image_id}"),
                                 s.box_xyxy) for s in shots], self.support_size, self.context)

    def __getitem__(self, item: tuple[int, int]) -> dict:
        index, draw = item
        rng = np.random.default_rng([self.seed, draw])
        rec = self.records[index]
        image = load_image(self.dataset.image_path(rec.image_id), what=f"query image {rec.image_id}")
        boxes = torch.tensor(rec.boxes_xyxy, dtype=torch.float32).reshape(-1, 4)
        if self.flip and rng.random() < 0.5:
            image = image[:, ::-1].copy()
            w = image.shape[1]
            boxes = torch.stack([w - boxes[:, 2], boxes[:, 1], w - boxes[:, 0], boxes[:, 3]], dim=1)
        classes = [rec.category_id, *self.negative_classes(rec, rng)]
        crops, crop_boxes = zip(*(self.supports(c, rec, rng) for c in classes))
        return {"image": torch.from_numpy(image).permute(2, 0, 1), "boxes": boxes, "image_id": rec.image_id,
                "category_ids": classes, "support_crops": torch.stack(crops), "support_boxes": torch.stack(crop_boxes),
                "draw": draw}


def collate_episodes(batch: list[dict]) -> dict:
    """Keep per-query items in lists; supports stacked to [B, ways, K, 3, S, S] uint8 and [B, ways, K, 4]."""
    return {"images": [b["image"] for b in batch], "boxes": [b["boxes"] for b in batch],
            "image_ids": [b["image_id"] for b in batch], "category_ids": [b["category_ids"] for b in batch],
            "support_crops": torch.stack([b["support_crops"] for b in batch]),
            "support_boxes": torch.stack([b["support_boxes"] for b in batch]), "draws": [b["draw"] for b in batch]}


def episode_inputs(batch: dict, device: torch.device | str = "cpu") -> dict:
    """Model inputs of a collated batch: branches (query, class) with the positive class first in each query.

    Returns a dict with ``images`` (list of [3, H, W] float in [0, 1]), ``crops`` [B * ways, K, 3, S, S] float,
    ``crop_boxes`` [B * ways, K, 4], ``query_index`` [B * ways], ``labels`` [B * ways] (0 = the query's class),
    and ``gt_boxes`` (the query's boxes for its positive branch, empty for negatives).
    """
    b, ways = batch["support_crops"].shape[:2]
    return {
        "images": [to_unit_float(im, device) for im in batch["images"]],
        "crops": to_unit_float(batch["support_crops"].flatten(0, 1), device),
        "crop_boxes": batch["support_boxes"].flatten(0, 1).to(device),
        **branch_targets(batch["boxes"], ways, device),
    }


def branch_targets(boxes: list[Tensor], ways: int, device: torch.device | str = "cpu") -> dict:
    """The branches of B queries x ``ways`` classes, positive class first: ``query_index`` [B * ways],
    ``labels`` [B * ways] (0 = the query's class) and ``gt_boxes`` (each query's boxes for its positive branch,
    empty for the negatives)."""
    gt = []
    for q in boxes:
        gt += [q.to(device)] + [torch.zeros(0, 4, device=device)] * (ways - 1)
    b = len(boxes)
    return {"query_index": torch.arange(b, device=device).repeat_interleave(ways),
            "labels": torch.arange(ways, device=device).repeat(b), "gt_boxes": gt}
