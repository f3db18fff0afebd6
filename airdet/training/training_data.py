"""Where training episodes come from: a COCO-format set's base classes, or a built synthetic benchmark rendered on
the fly. One function picks the source from ``cfg.data``; the loop never sees the difference."""
from __future__ import annotations

from pathlib import Path

from ..config import AirDetConfig
from ..data.base_set import prepare_base_set
from ..data.dataset import DatasetError, DetectionDataset, load_coco
from ..data.episodes import EpisodeDataset
from ..data.splits import coco_split
from ..data.support import SupportPool
from .distributed import DistInfo


def base_class_ids(ds: DetectionDataset, cfg: AirDetConfig) -> list[int]:
    d = cfg.data
    if d.coco_protocol:
        return coco_split(ds, "base")
    novel = {ds.category_id(n) for n in d.novel_classes}
    if d.base_classes:
        ids = [ds.category_id(n) for n in d.base_classes]
        overlap = novel & set(ids)
        if overlap:
            raise DatasetError(f"classes {[ds.categories[i] for i in overlap]} are both base and novel")
        return ids
    return sorted(c for c in ds.categories if c not in novel)


def build_episodes(cfg: AirDetConfig, info: DistInfo | None = None) -> tuple[EpisodeDataset, str]:
    d = cfg.data
    if d.synthetic:
        from ..synth.synthetic import SyntheticEpisodes

        if not (Path(d.synthetic) / "splits.json").is_file():
            raise DatasetError(f"data.synthetic={d.synthetic!r} is not a built benchmark (no splits.json); "
                               f"run: airdet bench build --out {d.synthetic}")
        episodes = SyntheticEpisodes(d.synthetic, d.shots, d.ways, cfg.model.input.support_size,
                                     cfg.model.input.support_context, cfg.train.episode_seed, d.synthetic_repeats,
                                     near_fraction=d.near_fraction, near_support_fraction=d.near_support_fraction)
        held = f" ({len(episodes.held_out)} held out for validation)" if episodes.held_out else ""
        return episodes, (f"synthetic: {len(episodes.assets)} base classes{held} from {d.synthetic}, rendered on "
                          "the fly")
    if not d.train_json:
        raise DatasetError("data.train_json is not set: give the COCO-format training annotations")
    ds = load_coco(d.train_json, d.train_images or None, name="train")
    base = base_class_ids(ds, cfg)
    records, report = prepare_base_set(ds, base, d.min_area)
    if not records:
        raise DatasetError(f"no training records left after preparation:\n{report}")
    pool = SupportPool(ds, base, min_area=d.min_area)
    episodes = EpisodeDataset(ds, records, pool, d.shots, d.ways, cfg.model.input.support_size,
                              cfg.model.input.support_context, cfg.train.episode_seed, d.flip)
    report.add(f"drop records without {d.shots} supports of their class and {d.ways - 1} absent classes",
               0, episodes.dropped)
    if not episodes.records:
        raise DatasetError(f"no usable training episodes:\n{report}")
    return episodes, str(report)
