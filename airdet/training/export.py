"""`airdet export`: turn a finished training run into a release file (fp16 safetensors + JSON with its summary)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..checkpoint import load_checkpoint, read_sidecar, save_checkpoint
from ..config import config_differences, config_to_dict, load_config
from ..model.losses import AGNOSTIC_LOSS_KEYS, LOSS_KEYS

# Where the data and outputs lived does not change the model.
NOT_PART_OF_THE_RECIPE = ("name", "data.synthetic", "train.output_dir", "model.backbone.weights",
                          "data.cache_workers")  # processes building the cache: each item draws from its own seed
# what a run may vary without leaving its recipe: kept from the run in the exported config
RUN_CHOICES = ("train.seed", "train.data_seed")


def final_losses(metrics_path: str | Path, last: int = 5) -> dict[str, float]:
    """Mean of each loss over the last ``last`` logged records (single records are too noisy at batch 2)."""
    records = [json.loads(line) for line in Path(metrics_path).read_text().splitlines() if line.strip()]
    records = [r for r in records if "total_loss" in r][-last:]
    if not records:
        raise ValueError(f"{metrics_path} holds no loss records")
    return {k: float(np.mean([r[k] for r in records])) for k in (*LOSS_KEYS, *AGNOSTIC_LOSS_KEYS, "total_loss")
            if k in records[0]}


def export_run(run_dir: str | Path, out: str | Path, half: bool = True, recipe: str | None = None,
               command: str | None = None, overrides: list[str] | None = None) -> dict:
    """Write ``out`` (+ ``.json``) from ``run_dir/model_final.safetensors`` and the run's logs.

    Args:
        run_dir: a finished ``airdet train`` output folder.
        out: the release file, ``*.safetensors``.
        half: store fp16 (loading casts back to fp32).
        recipe: the config file that trained it; its resolved config replaces the run's (only paths may differ).
        command: the command line that reproduces the run, kept in the JSON.
        overrides: the ``key=value`` overrides the run was trained with on top of ``recipe`` (``airdet train
            RECIPE key=value ...``); the recipe with them must describe the run.
    Returns:
        The training summary stored in the JSON.
    """
    run = Path(run_dir)
    model, cfg = load_checkpoint(run / "model_final.safetensors")
    if overrides and recipe is None:
        raise ValueError("overrides describe a run against its recipe: give --recipe with them")
    if recipe is not None:
        rcfg = load_config(recipe, overrides)
        diff = config_differences(config_to_dict(cfg), config_to_dict(rcfg),
                                  ignore=NOT_PART_OF_THE_RECIPE + RUN_CHOICES)
        if diff:
            with_overrides = f" with {' '.join(overrides)}" if overrides else ""
            raise ValueError(f"{run} was not trained with {recipe}{with_overrides}: {', '.join(diff[:8])} differ")
        # a second seed of a recipe is still that recipe
        rcfg.train.seed, rcfg.train.data_seed = cfg.train.seed, cfg.train.data_seed
        cfg = rcfg
    training = read_sidecar(run / "model_final.safetensors").get("training", {})
    summary = {**training, "final_losses_last5_logs": final_losses(run / "metrics.jsonl")}
    if recipe:
        summary["recipe"] = str(recipe)
        if overrides:
            summary["recipe_overrides"] = list(overrides)
    if command:
        summary["command"] = command
    save_checkpoint(out, model, cfg, half=half, extra={"training": summary})
    return summary

