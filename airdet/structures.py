"""Typed containers: detections returned to users and class prototypes cached by the detector."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor


@dataclass
class Detections:
    """Detections in one image.

    Attributes:
        boxes_xyxy: [D, 4] float32, XYXY in pixels of the input image.
        scores: [D] float32 foreground probabilities, descending.
        labels: [D] int64 index of each box's class in ``class_names``.
        class_names: the names of the classes that were registered when ``detect`` ran.
    """

    boxes_xyxy: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    class_names: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.scores)

    @property
    def names(self) -> list[str]:
        """The class name of each detection, [D]."""
        return [self.class_names[i] for i in self.labels.tolist()]

    def __repr__(self) -> str:
        return f"Detections({len(self)} boxes, classes={self.class_names})"


@dataclass
class ClassPrototypes:
    """Encoded supports of N classes, the only per-class state the model needs at inference.

    Attributes:
        rpn_kernels: level name -> [N, C_l], the support vector of each class for SCS (or A-RPN's res4 attention).
        roi: [N, C5, a, a] the aggregated prototype (GLR or mean) used by the relation head and PRE.
    """

    rpn_kernels: dict[str, Tensor]
    roi: Tensor

    def __len__(self) -> int:
        return self.roi.shape[0]

    def index(self, idx: Tensor | list[int]) -> ClassPrototypes:
        idx = torch.as_tensor(idx, dtype=torch.long, device=self.roi.device)
        return ClassPrototypes({k: v[idx] for k, v in self.rpn_kernels.items()}, self.roi[idx])

    def to(self, device: torch.device | str) -> ClassPrototypes:
        return ClassPrototypes({k: v.to(device) for k, v in self.rpn_kernels.items()}, self.roi.to(device))

    def detach(self) -> ClassPrototypes:
        return ClassPrototypes({k: v.detach() for k, v in self.rpn_kernels.items()}, self.roi.detach())

    @staticmethod
    def cat(items: list[ClassPrototypes]) -> ClassPrototypes:
        if not items:
            raise ValueError("cannot concatenate an empty list of prototypes")
        keys = items[0].rpn_kernels.keys()
        return ClassPrototypes({k: torch.cat([p.rpn_kernels[k] for p in items]) for k in keys},
                               torch.cat([p.roi for p in items]))
