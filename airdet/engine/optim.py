"""SGD with the release's parameter groups, and the warmup + multi-step learning-rate schedule."""
from __future__ import annotations

import bisect

import torch
from torch import nn

from ..model.airdet import AirDet


def parameter_groups(model: AirDet, lr: float, head_mult: float, early_mult: float, weight_decay: float
                     ) -> list[dict]:
    """Three groups: relation head + PRE at lr x head_mult, res2/res3 at lr x early_mult, the rest at lr.

    Frozen parameters are left out. Each group records its multiplier so the schedule can scale it.
    """
    head = {id(p) for p in model.roi_heads.parameters()}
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
                    early_mult: float) -> torch.optim.SGD:
    return torch.optim.SGD(parameter_groups(model, lr, head_mult, early_mult, weight_decay), lr=lr,
                           momentum=momentum, weight_decay=weight_decay)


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
