"""Per-module training health: is each of SCS, GLR and PRE actually doing something, and is it learning?

Measured at logging iterations only (forward hooks stay idle otherwise) and logged beside the losses:

- ``grad_ratio/<module>``: ||gradient|| / ||weights|| over the module's trainable parameters (before clipping),
  the step size a module gets relative to its weights; ~1e-5 means it is effectively frozen.
- ``scs_share``: rms of the SCS term ``scale * project4(fused)`` over rms of the res4 attention term in the RPN input.
- ``scs_scale``: SCS's learned scale.
- ``glr_weight_spread``: std of GLR's shot weights over the shots, averaged over classes and positions (0 = the
  plain mean of the shots), and ``glr_weight_max``: the mean largest weight (1/K for the plain mean).
- ``pre_kernel_rms``: rms of PRE's depth-wise kernels (0 = PRE is the identity).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from ..model.airdet import AirDet
from ..model.glr import ShotsAggregator
from ..model.scs import CrossScaleFusion


def _rms(x: Tensor) -> float:
    return float(x.detach().float().pow(2).mean().sqrt())


class ModuleHealth:
    """Hooks on one model; ``arm()`` before a forward to measure it, ``collect()`` after its backward."""

    def __init__(self, model: AirDet) -> None:
        self.model = model
        self.armed = False
        self.values: dict[str, float] = {}
        heads = model.roi_heads
        self.modules: dict[str, nn.Module] = {"backbone": model.backbone, "fusion": model.fusion, "rpn": model.rpn,
                                              "aggregator": model.aggregator, "classifier": heads.classifier,
                                              "box_mlp": heads.box_branch.mlp}
        if heads.box_branch.pre is not None:
            self.modules["pre"] = heads.box_branch.pre
        if model.pyramid is not None:
            self.modules["pyramid"] = model.pyramid
        self._handles = []
        if isinstance(model.fusion, CrossScaleFusion):
            self._handles.append(model.fusion.project4.register_forward_hook(self._on_scs_projection))
            self._handles.append(model.fusion.register_forward_hook(self._on_fusion))
        if isinstance(model.aggregator, ShotsAggregator):
            self._handles.append(model.aggregator.register_forward_hook(self._on_glr))
        if heads.box_branch.pre is not None:
            self._handles.append(heads.box_branch.pre.register_forward_hook(self._on_pre))
        self._scs_term: Tensor | None = None

    def arm(self) -> None:
        self.armed = True
        self.values = {}

    def _on_scs_projection(self, module: nn.Module, inputs, output: Tensor) -> None:
        if self.armed:
            self._scs_term = output.detach() * self.model.fusion.scale.detach()

    def _on_fusion(self, module: nn.Module, inputs, output: list[Tensor]) -> None:
        if self.armed and self._scs_term is not None:
            res4_term = output[0].detach() - self._scs_term  # the stride-16 level's map
            self.values["scs_share"] = _rms(self._scs_term) / max(_rms(res4_term), 1e-12)
            self.values["scs_scale"] = float(self.model.fusion.scale.detach())
            if self.model.fusion.fine:
                self.values["scs_fine_scale"] = float(self.model.fusion.fine_scale.detach())
            self._scs_term = None

    def _on_glr(self, module: ShotsAggregator, inputs, output: Tensor) -> None:
        if not self.armed or "glr_weight_spread" in self.values:  # the supports' forward, once
            return
        shots = inputs[0]
        if shots.shape[1] < 2:
            return
        # Recompute the weights without touching the BatchNorm statistics: momentum 0 keeps the running mean and
        # variance, and the batch counter is put back.
        norms = [m for m in module.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
        saved = [(m.momentum, m.num_batches_tracked.clone()) for m in norms]
        try:
            for m in norms:
                m.momentum = 0.0
            with torch.no_grad():
                w = module.shot_weights(shots.detach())  # [N, K, 1, h, w]
        finally:
            for m, (momentum, count) in zip(norms, saved):
                m.momentum = momentum
                m.num_batches_tracked.copy_(count)
        self.values["glr_weight_spread"] = float(w.std(dim=1).mean())
        self.values["glr_weight_max"] = float(w.amax(dim=1).mean())

    def _on_pre(self, module: nn.Module, inputs, output: Tensor) -> None:
        if self.armed:
            self.values["pre_kernel_rms"] = _rms(inputs[1])

    def collect(self) -> dict[str, float]:
        """The measured values plus each module's gradient / weight ratio; disarms the hooks."""
        for name, module in self.modules.items():
            g2 = w2 = 0.0
            for p in module.parameters():
                if p.requires_grad and p.grad is not None:
                    g2 += float(p.grad.detach().float().pow(2).sum())
                    w2 += float(p.detach().float().pow(2).sum())
            if w2 > 0:
                self.values[f"grad_ratio/{name}"] = math.sqrt(g2 / w2)
        self.armed = False
        return dict(self.values)

    def close(self) -> None:
        for h in self._handles:
            h.remove()
