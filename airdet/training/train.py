"""Episodic base training: one process or many under torchrun, exact resume, JSONL + TensorBoard logs.

    airdet train configs/synthetic_airdet_lite0.yaml data.synthetic=data/synth train.max_iter=2000
    torchrun --nproc_per_node 4 -m airdet.cli train configs/coco_r101_base.yaml
"""
from __future__ import annotations

import json
import math
import random
import time
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader

from ..build import build_model
from ..checkpoint import save_checkpoint
from ..config import AirDetConfig, config_to_dict
from ..data.episodes import EpisodeDataset, EpisodeSampler, collate_episodes, episode_inputs
from ..model.airdet import AirDet
from ..model.scs import shot_kernels
from ..model.losses import AGNOSTIC_LOSS_KEYS, LOSS_KEYS
from .distributed import DistInfo, all_reduce_mean, barrier, cleanup, init_distributed
from .cached_episodes import CachedEpisodes, cached_inputs, collate_cached
from .feature_cache import cache_spec, ensure_cache
from .health import ModuleHealth
from .metrics_log import MetricsLog
from .optim import build_optimizer, build_scheduler, schedule_steps
from .periodic_eval import periodic_eval
from .state import latest_checkpoint, load_training_state, save_training_state
from .training_data import build_episodes


class TrainingError(RuntimeError):
    """Training cannot go on (a non-finite loss, bad data); the last good checkpoint is untouched."""


class EpisodeModel(nn.Module):
    """Support encoding + detection losses in one forward, so that DDP sees every parameter's use."""

    def __init__(self, model: AirDet, support_res5_grad: bool = True) -> None:
        super().__init__()
        self.model = model
        self.support_res5_grad = support_res5_grad

    def forward(self, inputs: dict) -> dict[str, Tensor]:
        m = self.model
        if "feats" in inputs:  # a feature-cache episode: the frozen backbone's outputs are given
            feats, kernels, support_res4 = dict(inputs["feats"]), dict(inputs["kernels"]), inputs.get("support_res4")
            if support_res4 is None:  # a cache up to res3: res4 trains, on the cached res3 of queries and crops
                feats["res4"] = m.backbone.res4(feats["res3"])
                support_res4 = m.backbone.res4(inputs["support_res3"])
                kernels.update(shot_kernels({"res4": support_res4}, inputs["crop_boxes"], ("res4",),
                                            m.support_pooler_size))
            kernels = {lv: kernels[lv] for lv in m.fusion.levels}
            prototypes = m.encode_support_features(kernels, support_res4, inputs["crop_boxes"],
                                                   self.support_res5_grad)
            _, losses = m.forward_features(feats, inputs["image_sizes"], inputs["box_scales"], prototypes,
                                           inputs["query_index"], inputs["labels"], inputs["gt_boxes"],
                                           object_boxes=inputs.get("object_boxes"))
            return losses
        prototypes = m.encode_supports(inputs["crops"], inputs["crop_boxes"])
        _, losses = m(inputs["images"], prototypes, inputs["query_index"], inputs["labels"], inputs["gt_boxes"],
                      object_boxes=inputs.get("object_boxes"))
        return losses


def resolve_device(name: str) -> str:
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"train.device={name!r} but CUDA is not available")
    return name


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def train(cfg: AirDetConfig, resume: bool = False, progress: bool = True, episodes: EpisodeDataset | None = None,
          init_weights: str | Path | None = None, prepare_only: bool = False) -> dict:
    """Run (or resume) base training as ``cfg.train`` and ``cfg.data`` say; returns a summary dict.

    ``episodes`` replaces the ones ``cfg.data`` describes (fine-tuning passes its K-shot episodes), and
    ``init_weights`` starts from a model checkpoint instead of the preset's initialisation. ``prepare_only``
    prepares the training data (builds or checks the feature cache, or the episodes' records) and returns
    ``{"prepared": report}`` before any step or file of the run: a cache can be built ahead of a chain's stage, on
    a machine with more cores, and shared.

    Raises:
        DatasetError: missing or unusable training data.
        ResumeError: ``resume`` against a checkpoint of another config.
        TrainingError: a non-finite loss (the message names the iteration).
    """
    t_cfg = cfg.train
    device = resolve_device(t_cfg.device)
    info = init_distributed(device)
    try:
        return _train(cfg, resume, progress, device, info, episodes, init_weights, prepare_only)
    finally:
        cleanup(info)


def _train(cfg: AirDetConfig, resume: bool, progress: bool, device: str, info: DistInfo,
           episodes: EpisodeDataset | None, init_weights: str | Path | None, prepare_only: bool = False) -> dict:
    t_cfg = cfg.train
    if t_cfg.batch_size % info.world_size:
        raise ValueError(f"train.batch_size={t_cfg.batch_size} is not divisible by {info.world_size} ranks")
    per_rank = t_cfg.batch_size // info.world_size
    out = Path(t_cfg.output_dir)
    seed_everything(t_cfg.episode_seed)
    # Each module from its own stream of the run's seed: the same initial weights on every rank (DDP also
    # broadcasts rank 0's), and presets that share a module start it identically.
    model = build_model(cfg.model, seed=t_cfg.seed).to(device)
    init_note, new_params = "", []
    if init_weights is not None and not resume:  # (a resumed run restores its own weights)
        init_note, new_params = _load_initial_weights(model, init_weights, t_cfg.init_new_modules)
    if t_cfg.trainable_modules:
        train_only(model, t_cfg.trainable_modules)
    collate, to_inputs = collate_episodes, episode_inputs
    if episodes is None and cfg.data.feature_cache:
        episodes, prep_report = _cached_episodes(cfg, model, info, progress)
        collate, to_inputs = collate_cached, cached_inputs
    elif episodes is None:
        episodes, prep_report = build_episodes(cfg, info)
    else:
        prep_report = f"{len(episodes.records)} given episode records"
    if prepare_only:
        return {"prepared": prep_report, **({"init_weights": init_note} if init_note else {})}
    if model.agnostic is not None and any(k.startswith("agnostic.") for k in new_params):
        init_note += _start_agnostic(model, episodes)
    wrapper: nn.Module = EpisodeModel(model, t_cfg.support_res5_grad)
    if info.enabled:
        wrapper = nn.parallel.DistributedDataParallel(
            wrapper, device_ids=[info.local_rank] if device.startswith("cuda") else None)
    optimizer = build_optimizer(model, t_cfg.lr, t_cfg.momentum, t_cfg.weight_decay, t_cfg.head_lr_mult,
                                t_cfg.early_backbone_lr_mult, t_cfg.optimizer, t_cfg.head_modules, t_cfg.adam_beta2)
    anchored = _anchor_backbone(model, optimizer, cfg.model.backbone.name, cfg.model.backbone.weights, device,
                                t_cfg.backbone_anchor_decay)
    steps = schedule_steps(t_cfg.steps, t_cfg.step_fractions, t_cfg.max_iter)
    scheduler = build_scheduler(optimizer, t_cfg.warmup_iters, t_cfg.warmup_factor, steps, t_cfg.gamma)
    config_dict = config_to_dict(cfg)
    start_iter = 0
    if resume:
        last = latest_checkpoint(out)
        if last is None:
            raise FileNotFoundError(f"--resume: no checkpoint in {out}")
        meta = load_training_state(last, model, optimizer, scheduler, config_dict)
        start_iter = meta["iteration"]
    elif latest_checkpoint(out) is not None:
        raise FileExistsError(f"{out} already holds a run; pass --resume to continue it or choose another output_dir")
    if info.is_main:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(config_dict, indent=2))
        (out / "data_preparation.txt").write_text(prep_report + "\n" + init_note)
    sampler = EpisodeSampler(len(episodes.records), t_cfg.episode_seed, info.rank, info.world_size,
                             start=start_iter * t_cfg.batch_size, num_draws=t_cfg.max_iter * t_cfg.batch_size)
    loader = DataLoader(episodes, batch_size=per_rank, sampler=sampler, num_workers=cfg.data.num_workers,
                        collate_fn=collate, persistent_workers=cfg.data.num_workers > 0)
    use_amp = t_cfg.amp and device.startswith("cuda")
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    log = MetricsLog(out, info.is_main, start_iter)
    bar = None
    if progress and info.is_main:
        from tqdm import tqdm

        bar = tqdm(total=t_cfg.max_iter, initial=start_iter, desc="train", dynamic_ncols=True)
    train_mode(wrapper, model, t_cfg.trainable_modules)
    t_start, last_ckpt_s, iteration = time.perf_counter(), [], start_iter
    peak_rss = 0
    health = ModuleHealth(model) if t_cfg.health and info.is_main else None
    loss_keys = LOSS_KEYS + (AGNOSTIC_LOSS_KEYS if model.agnostic is not None else ())
    loss_sum, loss_count = torch.zeros(len(loss_keys)), 0  # averaged over each logging period
    for batch in loader:
        logged = info.is_main and ((iteration + 1) % t_cfg.log_period == 0 or iteration + 1 == t_cfg.max_iter
                                   or iteration == 0)
        if health is not None and logged:
            health.arm()
        inputs = to_inputs(batch, device)
        with torch.autocast("cuda", enabled=use_amp):
            losses = wrapper(inputs)
        total = sum(losses.values())
        values = all_reduce_mean(torch.stack([losses[k].detach().float() for k in loss_keys]), info)
        if not torch.isfinite(values).all() or not math.isfinite(float(total.detach())):
            named = {k: float(v) for k, v in zip(loss_keys, values)}
            raise TrainingError(f"non-finite loss at iteration {iteration + 1}: {named}; stopping. The last good "
                                f"checkpoint ({latest_checkpoint(out)}) is unchanged; lower train.lr or enable "
                                "train.clip_grad_norm")
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(total).backward()
        module_health = health.collect() if health is not None and logged else {}
        if t_cfg.clip_grad_norm > 0:
            scaler.unscale_(optimizer)
            torch.nn.utils.clip_grad_norm_(model.parameters(), t_cfg.clip_grad_norm)
        scaler.step(optimizer)
        scaler.update()
        _pull_towards_anchors(anchored, t_cfg.backbone_anchor_decay)
        scheduler.step()
        iteration += 1
        loss_sum += values.cpu()
        loss_count += 1
        if logged:
            elapsed = time.perf_counter() - t_start
            mean = loss_sum / loss_count
            record = {k: float(v) for k, v in zip(loss_keys, mean)}
            record.update(total_loss=float(mean.sum()), logged_iterations=loss_count,
                          lr=optimizer.param_groups[0]["lr"], iters_per_s=(iteration - start_iter) / max(elapsed, 1e-9),
                          **module_health)
            log.write(iteration, record)
            loss_sum, loss_count = torch.zeros(len(loss_keys)), 0
        if bar is not None:
            bar.update(1)
            bar.set_postfix({k.replace("loss_", ""): f"{float(v):.3f}" for k, v in zip(loss_keys, values)})
        if iteration % t_cfg.checkpoint_period == 0 or iteration == t_cfg.max_iter:
            if not all(torch.isfinite(p).all() for p in model.parameters()):
                raise TrainingError(f"non-finite weights after iteration {iteration}; not saving a checkpoint. "
                                    f"The last good one ({latest_checkpoint(out)}) is unchanged")
            if info.is_main:
                t0 = time.perf_counter()
                save_training_state(out, iteration, model, optimizer, scheduler, config_dict,
                                    sampler_position=iteration * t_cfg.batch_size, keep_last=t_cfg.keep_last)
                last_ckpt_s.append(time.perf_counter() - t0)
            barrier(info)
        if t_cfg.eval_period and iteration % t_cfg.eval_period == 0 and info.is_main:
            log.write(iteration, periodic_eval(model, cfg))
            train_mode(wrapper, model, t_cfg.trainable_modules)
        peak_rss = max(peak_rss, _rss_mb())
    wall = time.perf_counter() - t_start
    if health is not None:
        health.close()
    if bar is not None:
        bar.close()
    log.close()
    summary = {"iterations": iteration, "start_iteration": start_iter, "wall_s": wall, "world_size": info.world_size,
               "iters_per_s": (iteration - start_iter) / max(wall, 1e-9), "peak_rss_mb": peak_rss,
               "checkpoint_save_s": float(np.mean(last_ckpt_s)) if last_ckpt_s else None}
    if info.is_main and iteration >= t_cfg.max_iter:
        save_checkpoint(out / "model_final.safetensors", model, cfg, extra={"training": summary})
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def train_mode(wrapper: nn.Module, model: nn.Module, trainable: tuple[str, ...]) -> None:
    """Training mode, except for the modules ``train.trainable_modules`` leaves out: their BatchNorm statistics stay
    as they were too (in training mode every forward would move them, and with them the modes they serve)."""
    wrapper.train()
    if trainable:
        for name, child in model.named_children():
            if name not in trainable:
                child.eval()


def train_only(model: nn.Module, modules: tuple[str, ...]) -> None:
    """Stop the gradients of every top-level module of ``model`` but ``modules`` (``train.trainable_modules``)."""
    children = dict(model.named_children())
    unknown = [m for m in modules if m not in children]
    if unknown:
        raise ValueError(f"train.trainable_modules: no module {unknown} in the model; it has {sorted(children)}")
    for name, child in children.items():
        if name not in modules:
            child.requires_grad_(False)


def _load_initial_weights(model: AirDet, path: str | Path, new_modules: tuple[str, ...] = ()
                          ) -> tuple[str, list[str]]:
    """Copy a checkpoint's weights into ``model`` (a second stage, e.g. end to end after heads-only training);
    returns the line ``data_preparation.txt`` records for provenance, and the parameters new to it. Parameters
    under the prefixes ``new_modules`` may be missing from it (they keep their initialisation, and the line names
    them).

    Raises:
        FileNotFoundError: no such checkpoint.
        ValueError: its parameters are not this model's (another preset, other module switches), named.
    """
    from ..checkpoint import load_checkpoint
    from ..images import file_sha256

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"initial weights {path}: no such checkpoint file")
    source, _ = load_checkpoint(path)
    theirs, ours = source.state_dict(), model.state_dict()
    new = sorted(k for k in set(ours) - set(theirs) if k.startswith(tuple(new_modules))) if new_modules else []
    missing, extra = sorted(set(ours) - set(theirs) - set(new)), sorted(set(theirs) - set(ours))
    reshaped = sorted(k for k in set(ours) & set(theirs) if ours[k].shape != theirs[k].shape)
    if missing or extra or reshaped:
        def some(keys: list[str]) -> str:
            return ", ".join(keys[:4]) + (f" (+{len(keys) - 4} more)" if len(keys) > 4 else "")

        parts = [f"{what}: {some(keys)}" for what, keys in (("missing from it", missing), ("not in this model", extra),
                                                             ("other shapes", reshaped)) if keys]
        raise ValueError(f"initial weights {path} do not fit this config's model ({'; '.join(parts)}); start a "
                         "stage from a checkpoint of the same preset and module switches (model.scs/glr/pre)")
    model.load_state_dict(theirs, strict=not new)
    fresh = f"; new, from this run's seed: {', '.join(new)}" if new else ""
    return f"initial weights: {path} (sha256 {file_sha256(path)}){fresh}\n", new


def _start_agnostic(model: AirDet, episodes) -> str:
    """A class-agnostic proposal network new to the initial weights starts from the trained support-guided fusion
    and RPN, with the mean kernel of the cached classes' shots (the generic object they have seen most of); the
    line ``data_preparation.txt`` records."""
    if not isinstance(episodes, CachedEpisodes):
        model.agnostic.init_from(model.fusion, model.rpn)
        return "agnostic proposer: the trained fusion and RPN, kernels of ones\n"
    kernels = episodes.mean_kernels(model.fusion.levels, model.backbone, model.support_pooler_size)
    model.agnostic.init_from(model.fusion, model.rpn, kernels)
    return f"agnostic proposer: the trained fusion and RPN, the mean kernel of {len(episodes.classes)} classes' shots\n"


def _anchor_backbone(model: AirDet, optimizer: torch.optim.Optimizer, name: str, weights: str | None, device: str,
                     decay: float) -> list[tuple[dict, list[Tensor], list[Tensor]]]:
    """For L2-SP (``train.backbone_anchor_decay`` > 0): per optimizer group holding only backbone parameters, the
    group, its parameters and their ImageNet weights (a fresh backbone's, so a resumed run pulls towards the
    same ones); those groups' weight decay towards zero is switched off. Returns [] when off."""
    if decay <= 0:
        return []
    if weights is None:
        raise ValueError("train.backbone_anchor_decay pulls towards the backbone's pretrained weights, but "
                         "model.backbone.weights is unset")
    from ..build import build_backbone

    reference = dict(build_backbone(name, weights, 0).named_parameters())
    names = {id(p): n for n, p in model.backbone.named_parameters()}
    anchored = []
    for group in optimizer.param_groups:
        if group["params"] and all(id(p) in names for p in group["params"]):
            group["weight_decay"] = 0.0
            anchors = [reference[names[id(p)]].detach().to(device=device, dtype=p.dtype) for p in group["params"]]
            anchored.append((group, group["params"], anchors))
    return anchored


@torch.no_grad()
def _pull_towards_anchors(anchored: list[tuple[dict, list[Tensor], list[Tensor]]], decay: float) -> None:
    """w <- w - lr x decay x (w - w_anchor) for each anchored group, at the group's current rate."""
    for group, params, anchors in anchored:
        for p, a in zip(params, anchors):
            p.add_(p - a, alpha=-group["lr"] * decay)


def _cached_episodes(cfg: AirDetConfig, model: AirDet, info: DistInfo, progress: bool
                     ) -> tuple[CachedEpisodes, str]:
    """Build (rank 0) or wait for the feature cache of ``cfg.data``, and its episodes."""
    d = cfg.data
    spec = cache_spec(cfg, model.backbone)
    t0 = time.perf_counter()
    if info.is_main:
        folder = ensure_cache(d.feature_cache, d.synthetic, model.backbone, cfg.model.backbone.name, spec,
                              d.cache_workers, progress)
    barrier(info)
    folder = Path(d.feature_cache).expanduser() / spec.key()
    episodes = CachedEpisodes(folder, d.shots, d.ways, cfg.train.episode_seed, d.cache_empty_scenes)
    manifest = json.loads((folder / "manifest.json").read_text())
    empty = f" ({d.cache_empty_scenes} object-free)" if d.cache_empty_scenes else ""
    return episodes, (f"feature cache {folder}: {len(episodes.scenes)} scenes{empty}, {len(episodes.classes)} "
                      f"classes x {spec.shots_per_class} shots, {manifest['bytes'] / 2**30:.2f} GiB, built in "
                      f"{manifest['build_s']:.0f} s (ready after {time.perf_counter() - t0:.0f} s here)")


def _rss_mb() -> float:
    try:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    except ImportError:  # not on this platform
        return 0.0
