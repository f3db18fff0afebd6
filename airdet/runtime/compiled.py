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
from ..structures import ClassPrototypes, NegativeInputs


class CompiledTorchEngine:
    """``AirDet.detect`` with ``torch.compile(model.backbone)`` for the query images (an ``Engine``).

    Args:
        model: the model (not modified: the compiled wrapper shares its modules and weights).
        mode: inductor's mode ("default", "reduce-overhead", "max-autotune").
    """

    name = "torch-compile"
    support_backbone = None  # support crops keep the eager backbone: add_class never compiles

    def __init__(self, model: AirDet, mode: str = "default") -> None:
        self.model = model.eval()
        self.backbone = torch.compile(model.backbone, mode=mode, dynamic=False)

    def detect(self, images: list[Tensor], prototypes: ClassPrototypes, score_threshold: float | None = None,
               size: tuple[int, int] | None = None, negatives: NegativeInputs | None = None) -> list[dict]:
        """Detect all N classes of ``prototypes`` in every image ([3, H, W] RGB in [0, 1]); labels index them."""
        return self.model.detect(images, prototypes, score_threshold=score_threshold, backbone=self.backbone,
                                 size=size, negatives=negatives)
