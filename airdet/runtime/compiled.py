"""The PyTorch engine with the query backbone compiled by ``torch.compile`` (inductor): the same model and weights,
the backbone's convolutions, frozen BatchNorms, paddings and activations fused into generated kernels.

On this project's CPU the compiled backbone ran about 3x faster than eager (docs/benchmarks/torch_compile.md). The
first frame of each new input size pays the compilation (about a minute and a half on 2 cores); support crops keep
the eager backbone, so ``add_class`` never triggers one. The class-conditioned part stays eager: its shapes (proposals
per class, detections) change every frame.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..model.airdet import AirDet
from ..structures import ClassPrototypes


class CompiledTorchEngine:
    """``AirDet.detect``'s contract, with ``torch.compile(model.backbone)`` for the query images.

    Args:
        model: the model (not modified: the compiled wrapper shares its modules and weights).
        mode: inductor's mode ("default", "reduce-overhead", "max-autotune").
    """

    def __init__(self, model: AirDet, mode: str = "default") -> None:
        self.model = model.eval()
        self.backbone = torch.compile(model.backbone, mode=mode, dynamic=False)

    @torch.no_grad()
    def detect(self, images: list[Tensor], prototypes: ClassPrototypes, score_threshold: float | None = None
               ) -> list[dict]:
        """Detect all N classes of ``prototypes`` in every image ([3, H, W] RGB in [0, 1]); labels index them."""
        m = self.model
        b, n = len(images), len(prototypes)
        dev = prototypes.roi.device
        query_index = torch.arange(b, device=dev).repeat_interleave(n)
        labels = torch.arange(n, device=dev).repeat(b)
        batch, image_sizes, box_scales = m.transform(images)
        feats = self.backbone(batch)
        return m.forward_features(feats, image_sizes, box_scales, prototypes.index(labels), query_index, labels,
                                  score_threshold=score_threshold)[0]
