"""Training checkpoints that resume exactly and never unpickle.

A checkpoint is ``ckpt_<iter>.safetensors`` (model weights, optimizer buffers, torch RNG states) plus
``ckpt_<iter>.json`` (resolved config, iteration, optimizer hyper-parameters, scheduler, Python RNG state, sampler
position). Both are written atomically, then the pointer file ``last_checkpoint`` is replaced, so a crash or a full
disk at any moment leaves the previous checkpoint usable. The last K are kept.
"""
from __future__ import annotations

import json
import random
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from ..config import ConfigError, config_differences, config_to_dict, load_config
from ..images import atomic_write_bytes

POINTER = "last_checkpoint"
# Keys a resumed run may change: where and how often it writes, how long it runs, how it loads data.
RESUMABLE_CHANGES = ("train.output_dir", "train.max_iter", "train.checkpoint_period", "train.keep_last",
                     "train.log_period", "train.eval_period", "train.health", "data.num_workers")


class ResumeError(ValueError):
    """A checkpoint that cannot be resumed (missing, corrupt, or made with another config)."""


def _optimizer_split(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = optimizer.state_dict()
    tensors, scalars = {}, {}
    for pid, st in sd["state"].items():
        for key, val in st.items():
            if torch.is_tensor(val):
                tensors[f"optim.{pid}.{key}"] = val.detach().cpu().contiguous()
            else:
                scalars[f"{pid}.{key}"] = val
    groups = [{k: v for k, v in g.items()} for g in sd["param_groups"]]
    return tensors, {"param_groups": groups, "scalars": scalars}


def save_training_state(out_dir: Path, iteration: int, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
                        scheduler, config: dict, sampler_position: int, keep_last: int = 3,
                        extra: dict | None = None) -> Path:
    """Write the checkpoint of the state *after* ``iteration`` iterations, then prune to the last ``keep_last``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = f"ckpt_{iteration:07d}"
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    opt_tensors, opt_meta = _optimizer_split(optimizer)
    tensors.update(opt_tensors)
    tensors["rng.torch"] = torch.get_rng_state()
    if torch.cuda.is_available():
        for i, s in enumerate(torch.cuda.get_rng_state_all()):
            tensors[f"rng.cuda.{i}"] = s
    py_state = random.getstate()
    meta = {"iteration": iteration, "config": config, "optimizer": opt_meta,
            "scheduler": scheduler.state_dict() if scheduler is not None else None,
            "python_rng": [py_state[0], list(py_state[1]), py_state[2]], "sampler_position": sampler_position,
            **(extra or {})}
    meta["scheduler"] = {k: v for k, v in (meta["scheduler"] or {}).items() if k != "lr_lambdas"}
    atomic_write_bytes(out_dir / f"{stem}.safetensors", save_safetensors(tensors))
    atomic_write_bytes(out_dir / f"{stem}.json", json.dumps(meta, default=str).encode())
    atomic_write_bytes(out_dir / POINTER, stem.encode())
    for old in sorted(out_dir.glob("ckpt_*.safetensors"))[:-keep_last] if keep_last > 0 else []:
        old.unlink(missing_ok=True)
        old.with_suffix(".json").unlink(missing_ok=True)
    return out_dir / f"{stem}.safetensors"


def latest_checkpoint(out_dir: Path) -> Path | None:
    pointer = out_dir / POINTER
    if not pointer.is_file():
        return None
    path = out_dir / f"{pointer.read_text().strip()}.safetensors"
    return path if path.is_file() else None


def _with_defaults(saved: dict) -> dict:
    """A saved run's config with the keys added to the schema since filled with their defaults (each new key's
    default computes what the code did before it existed), so that a run resumes across such a version."""
    try:
        return config_to_dict(load_config(saved))
    except ConfigError:  # a key since removed or renamed: compare as saved, and name it
        return saved


def load_training_state(path: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer, scheduler,
                        config: dict) -> dict:
    """Restore everything ``save_training_state`` wrote; returns its JSON metadata.

    Raises:
        ResumeError: the checkpoint is unreadable, or its config differs from ``config`` (the keys are named).
    """
    try:
        tensors = load_safetensors(path.read_bytes())
        meta = json.loads(path.with_suffix(".json").read_text())
    except (SafetensorError, OSError, json.JSONDecodeError, ValueError) as e:
        raise ResumeError(f"cannot read training checkpoint {path} ({e})") from e
    diffs = config_differences(_with_defaults(meta["config"]), config, ignore=RESUMABLE_CHANGES)
    if diffs:
        raise ResumeError(f"{path} was made with a different config; differing keys: {', '.join(diffs[:8])}. "
                          "Resume with the same config, or start a new output_dir")
    model.load_state_dict({k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")})
    sd = optimizer.state_dict()
    state: dict = {}
    for k, v in tensors.items():
        if k.startswith("optim."):
            _, pid, key = k.split(".", 2)
            state.setdefault(int(pid), {})[key] = v
    for k, v in meta["optimizer"]["scalars"].items():
        pid, key = k.split(".", 1)
        state.setdefault(int(pid), {})[key] = v
    groups = meta["optimizer"]["param_groups"]
    for g, saved in zip(sd["param_groups"], groups):
        saved["params"] = g["params"]
    optimizer.load_state_dict({"state": state, "param_groups": groups})
    if scheduler is not None and meta.get("scheduler"):
        scheduler.load_state_dict({**scheduler.state_dict(), **meta["scheduler"]})
    torch.set_rng_state(tensors["rng.torch"])
    cuda_states = [tensors[k] for k in sorted(t for t in tensors if t.startswith("rng.cuda."))]
    if cuda_states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(cuda_states[: torch.cuda.device_count()])
    v, st, gauss = meta["python_rng"]
    random.setstate((v, tuple(st), gauss))
    return meta
