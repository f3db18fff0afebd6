"""Checkpoints: tensors in safetensors, the resolved config as JSON beside them. Loading never unpickles."""
from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors
from torch import nn

from .build import build_model
from .config import AirDetConfig, ConfigError, config_to_dict, load_config
from .images import atomic_write_bytes
from .model.airdet import AirDet

FORMAT = "airdet-checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint that is corrupt, not ours, or of another architecture."""


def config_path(path: str | Path) -> Path:
    """The JSON config that sits beside a checkpoint: ``model.safetensors`` -> ``model.json``."""
    return Path(path).with_suffix(".json")


def read_sidecar(path: str | Path) -> dict:
    """The JSON beside a checkpoint: ``{"format", "config", "sha256", ...}`` (``training`` for exported models).

    Raises:
        FileNotFoundError: no JSON beside the checkpoint.
        CheckpointError: a file that is not an airdet checkpoint's JSON.
    """
    side = config_path(path)
    if not side.is_file():
        raise FileNotFoundError(f"no {side.name} beside the checkpoint {path} (it holds the model's config)")
    try:
        data = json.loads(side.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as e:
        raise CheckpointError(f"{side} is not an airdet checkpoint config ({e})") from e
    if not isinstance(data, dict) or not isinstance(data.get("config"), dict):
        raise CheckpointError(f"{side} is not an airdet checkpoint config (no 'config' mapping)")
    return data


def model_fingerprint(model: nn.Module, legacy: bool = False) -> str:
    """A short hash of the architecture and weights (names, shapes, dtypes, sums and a sample of each tensor).

    Class banks and exported engines store it so that prototypes are never used with a model that did not make them.
    The sums accumulate in float64: a float32 sum's last digits depend on how many threads reduce it, and the
    fingerprint must not (``legacy=True`` gives the float32 form that bank files written before carry).
    """
    h = hashlib.sha256()
    for name, t in sorted(model.state_dict().items()):
        flat = t.detach().flatten().float().cpu()
        sample = flat[:: max(1, len(flat) // 16)][:16]
        total = flat.sum() if legacy else flat.double().sum()
        h.update(f"{name}:{tuple(t.shape)}:{t.dtype}:{total.item():.6e}:".encode())
        h.update(sample.numpy().round(6).tobytes())
    return h.hexdigest()[:16]


def save_checkpoint(path: str | Path, model: AirDet, cfg: AirDetConfig, half: bool = False,
                    extra: dict | None = None) -> Path:
    """Write ``path`` (safetensors) and its JSON config atomically.

    Args:
        path: destination, conventionally ``*.safetensors``.
        model: the model whose state dict is saved.
        cfg: its resolved config.
        half: store floating tensors as fp16 (halves the file; loading casts back to fp32).
        extra: JSON-serialisable facts to keep in the sidecar (training summary, ...).
    """
    path = Path(path)
    state = {}
    for k, v in model.state_dict().items():
        v = v.detach().cpu().contiguous()
        state[k] = v.half() if half and v.is_floating_point() else v
    meta = {"format": FORMAT, "config": json.dumps(config_to_dict(cfg))}
    blob = save_safetensors(state, metadata=meta)
    sidecar = {"format": FORMAT, "config": config_to_dict(cfg), "sha256": hashlib.sha256(blob).hexdigest(),
               **(extra or {})}
    atomic_write_bytes(path, blob)
    atomic_write_bytes(config_path(path), json.dumps(sidecar, indent=2).encode())
    return path


def _config_of(path: Path, blob_sha256: str, verify: bool) -> dict:
    """The config dict of a checkpoint: from its JSON (whose SHA-256 is checked) or, without one, embedded."""
    if config_path(path).is_file():
        side = read_sidecar(path)
        if side.get("format", FORMAT) != FORMAT:
            raise CheckpointError(f"{config_path(path)} is of format {side.get('format')!r}, not {FORMAT}")
        recorded = side.get("sha256")
        if recorded is None:
            warnings.warn(f"{config_path(path)} records no SHA-256: the weights cannot be verified", stacklevel=3)
        elif recorded != blob_sha256:
            if verify:
                raise CheckpointError(
                    f"{path} does not match the SHA-256 recorded in {config_path(path).name} ({blob_sha256[:12]}... vs "
                    f"{str(recorded)[:12]}...): the file was changed or damaged. Restore it, or pass verify=False "
                    "to load it anyway")
            warnings.warn(f"{path}: SHA-256 mismatch ignored (verify=False); the weights are not the recorded ones",
                          stacklevel=3)
        return side["config"]
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    if meta.get("format") != FORMAT or "config" not in meta:
        raise CheckpointError(f"{path} has no {config_path(path).name} beside it and no embedded airdet config")
    try:
        cfg = json.loads(meta["config"])
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: its embedded config is not JSON ({e})") from e
    if not isinstance(cfg, dict):
        raise CheckpointError(f"{path}: its embedded config is not a mapping")
    return cfg


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu", verify: bool = True,
                    overrides: list[str] | None = None) -> tuple[AirDet, AirDetConfig]:
    """Build the model its config describes and load its weights, after checking them.

    ``overrides`` (dotted ``key=value``, as in ``load_config``) change the stored config before the model is built:
    inference settings such as ``model.rpn.post_nms_top_n_test=50``; one that changes the architecture is refused
    when the weights do not fit it.

    The weights' SHA-256 must match the one recorded in the JSON beside them (``verify=False`` loads them anyway,
    with a warning); a checkpoint with no JSON must embed its config (``save_checkpoint`` always does).

    Raises:
        FileNotFoundError: no such checkpoint.
        CheckpointError: a corrupt or changed file, an unknown format, a config this version cannot read, or weights
            that do not fit the configured architecture.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    blob = path.read_bytes()
    try:
        state = load_safetensors(blob)
    except (SafetensorError, ValueError, OSError) as e:
        raise CheckpointError(f"{path} is not a readable safetensors checkpoint ({e})") from e
    cfg_dict = _config_of(path, hashlib.sha256(blob).hexdigest(), verify)
    try:
        cfg = load_config(cfg_dict, overrides)
    except (ConfigError, TypeError, ValueError, AttributeError, FileNotFoundError) as e:
        raise CheckpointError(f"the config of {path} does not fit this version of airdet: {e}") from e
    cfg.model.backbone.weights = None  # the checkpoint carries the backbone's weights
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            model = build_model(cfg.model)
    except (ValueError, KeyError, TypeError, RuntimeError) as e:
        raise CheckpointError(f"the config of {path} does not describe a model airdet can build: {e}") from e
    check_state_dict(model, state, str(path))
    bad = [k for k, v in state.items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise CheckpointError(f"{path} holds non-finite weights in {len(bad)} tensors (e.g. {', '.join(bad[:3])})")
    model.load_state_dict({k: v.to(model.state_dict()[k].dtype) for k, v in state.items()})
    return model.to(device), cfg


def check_state_dict(model: nn.Module, state: dict[str, torch.Tensor], source: str) -> None:
    """Raise CheckpointError naming the missing, unexpected and mis-shaped tensors, if any."""
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    got = {k: tuple(v.shape) for k, v in state.items()}
    missing = sorted(set(expected) - set(got))
    unexpected = sorted(set(got) - set(expected))
    shapes = sorted(k for k in set(expected) & set(got) if expected[k] != got[k])
    kinds = model.state_dict()
    dtypes = sorted(k for k in set(expected) & set(got)
                    if kinds[k].is_floating_point() != state[k].is_floating_point())
    if dtypes:
        raise CheckpointError(f"{source}: {len(dtypes)} tensors have the wrong kind of dtype (e.g. {dtypes[0]}: "
                              f"{state[dtypes[0]].dtype}, expected {kinds[dtypes[0]].dtype})")
    if missing or unexpected or shapes:
        parts = []
        for label, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", shapes)):
            if keys:
                parts.append(f"{len(keys)} {label} (e.g. {', '.join(keys[:3])})")
        raise CheckpointError(f"{source} is a checkpoint of another architecture: " + "; ".join(parts))
