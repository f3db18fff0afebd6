"""The paper's fine-tuned comparison rows: fine-tune a base-trained model on the K-shot novel data.

AirDet's point is that it needs none of this (zero minutes); this exists to measure what fine-tuning costs and buys.
"""
from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import yaml

from ..checkpoint import read_sidecar
from ..config import AirDetConfig, ConfigError, apply_updates, config_to_dict, load_config
from ..data.base_set import prepare_base_set
from ..data.dataset import DatasetError, DetectionDataset, load_coco
from ..data.episodes import EpisodeDataset
from ..data.support import SupportPool
from ..images import atomic_write_bytes
from .train import train


def kshot_dataset(ds: DetectionDataset, category_ids: list[int], shots: int, seed: int
                  ) -> tuple[DetectionDataset, dict]:
    """K boxes per class on K different images, sampled with ``seed``; only those boxes are kept.

    Returns (the K-shot data set, the same supports in the evaluator's support-file format).
    """
    pool = SupportPool(ds, category_ids)
    rng = np.random.default_rng(seed)
    chosen = {c: pool.sample(c, shots, rng) for c in category_ids}
    ann_ids = {s.annotation_id for shots_ in chosen.values() for s in shots_}
    anns = [a for a in ds.annotations if a.id in ann_ids]
    images = {a.image_id: ds.images[a.image_id] for a in anns}
    few = DetectionDataset(images, anns, {c: ds.categories[c] for c in category_ids}, ds.image_root, Counter(),
                           f"{ds.name}_{shots}shot")
    support_file = {"shots": shots, "groups": [{str(c): [{"image_id": s.image_id, "bbox_xyxy": s.box_xyxy}
                                                         for s in v] for c, v in chosen.items()}]}
    return few, support_file


def apply_train_recipe(cfg: AirDetConfig, recipe: str | Path) -> None:
    """Apply a fine-tuning recipe (a YAML file with only a ``train:`` mapping) to ``cfg`` in place.

    The model part of the config is the checkpoint's and cannot change, so any other section is refused.
    """
    path = Path(recipe)
    if not path.is_file():
        raise FileNotFoundError(f"no fine-tuning recipe at {path}")
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict) or set(data) - {"train"}:
        extra = sorted(set(data) - {"train"}) if isinstance(data, dict) else [type(data).__name__]
        raise ConfigError(f"{path}: a fine-tuning recipe holds only a 'train:' mapping (the model is the "
                          f"checkpoint's); found {extra}")
    apply_updates(cfg, {"train": data.get("train") or {}})


def finetune(checkpoint: str | Path, data_json: str | Path, classes: list[str], shots: int, output_dir: str | Path,
             images: str | Path | None = None, seed: int = 0, overrides: list[str] | None = None,
             progress: bool = True, recipe: str | Path | None = None) -> dict:
    """Fine-tune ``checkpoint`` on K shots of ``classes`` (2-way episodes among them); returns the summary with
    ``finetune_minutes``. The schedule comes from ``recipe`` (e.g. ``configs/coco_r101_finetune.yaml``: the
    paper's lr 0.001 for ~3000 iterations), then ``overrides``, over the checkpoint's own config.

    Writes ``output_dir/model_final.safetensors`` and ``output_dir/supports.json`` (the shots, reusable by
    ``airdet eval --support-file`` so the fine-tuned model is evaluated on the supports it was tuned on).
    """
    cfg = load_config(read_sidecar(checkpoint)["config"])
    if recipe is not None:
        apply_train_recipe(cfg, recipe)
    cfg = load_config(config_to_dict(cfg), [f"train.output_dir={output_dir}", *(overrides or [])])
    ds = load_coco(data_json, images, name="finetune")
    ids = [ds.category_id(n) for n in classes]
    if len(ids) < 2:
        raise DatasetError("fine-tuning uses 2-way episodes among the novel classes: give at least 2 classes")
    few, support_file = kshot_dataset(ds, ids, shots, seed)
    records, _ = prepare_base_set(few, ids, min_area=0)
    episodes = EpisodeDataset(few, records, SupportPool(few, ids), shots=shots, ways=2,
                              support_size=cfg.model.input.support_size, context=cfg.model.input.support_context,
                              seed=seed, flip=cfg.data.flip, self_support=True)
    summary = train(cfg, progress=progress, episodes=episodes, init_weights=checkpoint)
    summary["finetune_minutes"] = summary["wall_s"] / 60
    out = Path(output_dir)
    atomic_write_bytes(out / "supports.json", json.dumps(support_file, indent=2).encode())
    atomic_write_bytes(out / "summary.json", json.dumps(summary, indent=2).encode())
    return summary
