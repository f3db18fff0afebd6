"""SGD (as released) or AdamW over the release's parameter groups, and the warmup + multi-step schedule."""
from __future__ import annotations

import bisect

import torch
from torch import nn

from ..model.airdet import AirDet


def parameter_groups(model: AirDet, lr: float, head_mult: float, early_mult: float, weight_decay: float,
                     head_modules: tuple[str, ...] = ("roi_heads",)) -> list[dict]:
    """Three groups: the ``head_modules`` (top-level children, e.g. roi_heads) at lr x head_mult, res2/res3 at
    lr x early_mult, the rest at lr.

    Frozen parameters are left out. Each group records its multiplier so the schedule can scale it.
    """
    children = dict(model.named_children())
    unknown = [m for m in head_modules if m not in children]
    if unknown:
        raise ValueError(f"train.head_modules: no module {unknown} in the model; it has {sorted(children)}")
    head = {id(p) for m in head_modules for p in children[m].parameters()}
    early = {id(p) for m in (model.backbone.res2, model.backbone.res3) for p in m.parameters()}
    groups: dict[str, list[nn.Parameter]] = {"head": [], "early_backbone": [], "base": []}
    for p in model.parameters():
        if not p.requires_grad:
            continue
        key = "head" if id(p) in head else "early_backbone" if id(p) in early else "base"
        groups[key].append(p)
    mults = {"head": head_mult, "early_backbone": early_mult, "base": 1.0}
    return [{"params": ps, "lr": lr * mults[k], "lr_mult": mults[k], "name": k, "weight_decay": weight_decay}
            for k, ps in groups.items() if ps]


def build_optimizer(model: AirDet, lr: float, momentum: float, weight_decay: float, head_mult: float,
                    early_mult: float, name: str = "sgd", head_modules: tuple[str, ...] = ("roi_heads",),
                    beta2: float = 0.999) -> torch.optim.Optimizer:
    """SGD with momentum, or AdamW (betas = (momentum, beta2), decoupled weight decay), over ``parameter_groups``."""
    groups = parameter_groups(model, lr, head_mult, early_mult, weight_decay, head_modules)
    if name == "sgd":
        return torch.optim.SGD(groups, lr=lr, momentum=momentum, weight_decay=weight_decay)
    if name == "adamw":
        return torch.optim.AdamW(groups, lr=lr, betas=(momentum, beta2), weight_decay=weight_decay)
    raise ValueError(f"train.optimizer must be 'sgd' or 'adamw', got {name!r}")


def schedule_steps(steps: tuple[int, ...], step_fractions: tuple[float, ...], max_iter: int) -> tuple[int, ...]:
    """The iterations where the rate drops: ``steps``, or ``step_fractions`` of ``max_iter`` when given."""
    if step_fractions:
        if any(not 0 < f <= 1 for f in step_fractions):
            raise ValueError(f"train.step_fractions must lie in (0, 1], got {list(step_fractions)}")
        return tuple(round(f * max_iter) for f in step_fractions)
    return tuple(steps)


def lr_factor(iteration: int, warmup_iters: int, warmup_factor: float, steps: tuple[int, ...], gamma: float) -> float:
    """Linear warmup from ``warmup_factor`` to 1 over ``warmup_iters``, then x gamma at each step."""
    decay = gamma ** bisect.bisect_right(list(steps), iteration)
    if iteration < warmup_iters:
        alpha = iteration / warmup_iters
        return decay * (warmup_factor * (1 - alpha) + alpha)
    return decay


def build_scheduler(optimizer: torch.optim.Optimizer, warmup_iters: int, warmup_factor: float,
                    steps: tuple[int, ...], gamma: float) -> torch.optim.lr_scheduler.LambdaLR:
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda it: lr_factor(it, warmup_iters, warmup_factor, steps, gamma))
