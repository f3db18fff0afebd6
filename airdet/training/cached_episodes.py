"""Reading a feature cache (``airdet.training.feature_cache`` builds it): training episodes drawn from its scenes
and shots, their batching, and a batch's inputs for ``EpisodeModel``."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from ..data.episodes import branch_targets
from ..model.scs import shot_kernels
from .feature_cache import CacheError, CacheSpec


class CachedEpisodes(Dataset):
    """N-way K-shot episodes over a built feature cache; an episode is fixed by (seed, draw id), like
    ``SyntheticEpisodes``, so the trainer's sampler, resume and ranks work unchanged.

    Args:
        folder: a cache folder from ``ensure_cache``.
        shots, ways: K (at most the cache's shots per class) and N.
        seed: base seed of the episode draws.
        empty_scenes: object-free scenes to draw from besides the cache's scenes (the first this many of its empty
            shards); their episodes have every branch negative.
    """

    def __init__(self, folder: str | Path, shots: int, ways: int = 2, seed: int = 0, empty_scenes: int = 0) -> None:
        self.folder = Path(folder)
        manifest = json.loads((self.folder / "manifest.json").read_text())
        spec = {k: tuple(v) if isinstance(v, list) else v for k, v in manifest["spec"].items()}
        self.spec = CacheSpec(**{**spec, "empty_scenes": empty_scenes})
        missing = [n for n in self.spec.scene_shards() + self.spec.shot_shards() + self.spec.empty_shards()
                   if n not in manifest.get("shards", {})]
        if missing:
            raise CacheError(f"{self.folder}: the cache is incomplete (first missing shard: {missing[0]}); build it "
                             "with ensure_cache")
        if shots > self.spec.shots_per_class:
            raise CacheError(f"data.shots={shots} but the cache holds {self.spec.shots_per_class} shots per class")
        self.shots, self.ways, self.seed = shots, ways, seed
        self._arrays: dict[str, dict[str, np.ndarray]] = {}
        self.scenes: list[tuple[str, int, dict]] = []  # (shard, row, record)
        for name in self.spec.scene_shards():
            meta = json.loads((self.folder / name / "meta.json").read_text())
            self.scenes += [(name, row, rec) for row, rec in enumerate(meta["records"])]
        for name in self.spec.empty_shards():
            meta = json.loads((self.folder / name / "meta.json").read_text())
            room = self.spec.scenes + empty_scenes - len(self.scenes)
            self.scenes += [(name, row, rec) for row, rec in enumerate(meta["records"][:room])]
        self.class_rows: dict[int, tuple[str, int]] = {}
        for name in self.spec.shot_shards():
            meta = json.loads((self.folder / name / "meta.json").read_text())
            self.class_rows.update({c: (name, row) for row, c in enumerate(meta["classes"])})
        self.classes = sorted(self.class_rows)
        self.records = list(range(len(self.scenes)))  # the sampler only needs the count
        self.dropped = 0

    def __len__(self) -> int:
        return len(self.records)

    def _array(self, shard: str, name: str) -> np.ndarray:
        arrays = self._arrays.setdefault(shard, {})
        if name not in arrays:  # opened lazily, once per process (DataLoader workers open their own)
            arrays[name] = np.load(self.folder / shard / f"{name}.npy", mmap_mode="r")
        return arrays[name]

    def __getitem__(self, item: tuple[int, int]) -> dict:
        index, draw = item
        rng = np.random.default_rng([self.seed, draw])
        shard, row, rec = self.scenes[index]
        present = set(rec["present"])
        options = [c for c in self.classes if c not in present]
        # an object-free scene's branches are all negative: ``ways`` absent classes, the first one with no boxes
        absent = self.ways - 1 if rec["positive"] is not None else self.ways
        negatives = [options[i] for i in rng.choice(len(options), size=absent, replace=False)]
        classes = [rec["positive"], *negatives] if rec["positive"] is not None else negatives
        levels, top = self.spec.levels(), self.spec.top
        kernels: dict[str, list[Tensor]] = {lv: [] for lv in levels}
        maps, boxes = [], []
        for c in classes:
            cshard, crow = self.class_rows[c]
            pick = np.sort(rng.choice(self.spec.shots_per_class, size=self.shots, replace=False))
            for lv in levels:
                kernels[lv].append(torch.from_numpy(np.array(self._array(cshard, f"kernel_{lv}")[crow, pick])))
            first = crow * self.spec.shots_per_class
            maps.append(torch.from_numpy(np.array(self._array(cshard, top)[first + pick])).float())
            boxes.append(torch.from_numpy(np.array(self._array(cshard, "boxes")[crow, pick])))
        return {"feats": {lv: torch.from_numpy(np.array(self._array(shard, lv)[row])).float() for lv in levels},
                "image_size": torch.tensor(rec["image_size"]), "box_scale": torch.tensor(rec["box_scale"]),
                "boxes": torch.tensor(rec["boxes"], dtype=torch.float32).reshape(-1, 4),
                "kernels": {lv: torch.stack(v) for lv, v in kernels.items()}, f"support_{top}": torch.cat(maps),
                "support_boxes": torch.stack(boxes), "category_ids": classes, "draw": draw,
                # every object's box (caches built before them have none: the agnostic proposer cannot train on them)
                **({"objects": torch.tensor(rec["objects"], dtype=torch.float32).reshape(-1, 4)}
                   if "objects" in rec else {})}

    @torch.no_grad()
    def mean_kernels(self, levels: tuple[str, ...], backbone, pooler_size: int, sample: int = 256
                     ) -> dict[str, Tensor]:
        """The mean support kernel {level: [C]} over the cached classes' shots; a level above the cache's top (res4
        over a res3 cache) from ``sample`` shots run through ``backbone.res4``."""
        out = {}
        cached = [lv for lv in levels if lv in self.spec.levels()]
        for lv in cached:
            parts = [np.asarray(self._array(name, f"kernel_{lv}"), dtype=np.float64) for name in self.spec.shot_shards()]
            out[lv] = torch.from_numpy(np.concatenate([p.reshape(-1, p.shape[-1]) for p in parts]).mean(axis=0)).float()
        for lv in levels:
            if lv in cached:
                continue
            if lv != "res4" or self.spec.top != "res3":
                raise CacheError(f"no cached kernels of {lv} in a cache up to {self.spec.top}")
            name = self.spec.shot_shards()[0]
            maps = torch.from_numpy(np.array(self._array(name, "res3")[:sample])).float()
            boxes = torch.from_numpy(np.array(self._array(name, "boxes"))).reshape(-1, 4)[: len(maps)]
            res4 = backbone.res4(maps)
            out[lv] = shot_kernels({"res4": res4}, boxes[None], ("res4",), pooler_size)["res4"][0].mean(dim=0)
        return out


def collate_cached(batch: list[dict]) -> dict:
    """Stack a batch of cached episodes; query maps of different sizes are zero-padded to the largest (a batch of
    one, the CPU recipe, pads nothing)."""
    feats = {}
    for lv in batch[0]["feats"]:
        maps = [b["feats"][lv] for b in batch]
        h, w = max(m.shape[1] for m in maps), max(m.shape[2] for m in maps)
        out = maps[0].new_zeros(len(maps), maps[0].shape[0], h, w)
        for i, m in enumerate(maps):
            out[i, :, : m.shape[1], : m.shape[2]] = m
        feats[lv] = out
    return {"feats": feats, "image_sizes": torch.stack([b["image_size"] for b in batch]),
            "box_scales": torch.stack([b["box_scale"] for b in batch]), "boxes": [b["boxes"] for b in batch],
            "kernels": {lv: torch.cat([b["kernels"][lv] for b in batch]) for lv in batch[0]["kernels"]},
            **{k: torch.cat([b[k] for b in batch]) for k in ("support_res3", "support_res4") if k in batch[0]},
            "support_boxes": torch.stack([b["support_boxes"] for b in batch]),
            "category_ids": [b["category_ids"] for b in batch], "draws": [b["draw"] for b in batch],
            **({"objects": [b["objects"] for b in batch]} if all("objects" in b for b in batch) else {})}


def cached_inputs(batch: dict, device: torch.device | str = "cpu") -> dict:
    """Model inputs of a collated cached batch, laid out as ``episode_inputs`` (positive branch first per query)."""
    ways = batch["support_boxes"].shape[1]
    return {"feats": {lv: v.to(device) for lv, v in batch["feats"].items()},
            "image_sizes": batch["image_sizes"].to(device), "box_scales": batch["box_scales"].to(device),
            "kernels": {lv: v.to(device) for lv, v in batch["kernels"].items()},
            **{k: batch[k].to(device) for k in ("support_res3", "support_res4") if k in batch},
            "crop_boxes": batch["support_boxes"].flatten(0, 1).to(device),
            **({"object_boxes": [o.to(device) for o in batch["objects"]]} if "objects" in batch else {}),
            **branch_targets(batch["boxes"], ways, device)}
