"""Typed containers: detections returned to users and class prototypes cached by the detector."""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from typing import TYPE_CHECKING, Union

import numpy as np

if TYPE_CHECKING:  # torch is imported where a method needs it: the ONNX runtime install has none
    from torch import Tensor

Array = Union["Tensor", np.ndarray]


@dataclass
class Detections:
    """Detections in one image.

    Attributes:
        boxes_xyxy: [D, 4] float32, XYXY in pixels of the input image.
        scores: [D] float32 foreground probabilities, descending (per-class calibrated ones where the detector's
            ``calibrated_scores`` is on, with the model's own in ``raw_scores``).
        labels: [D] int64 index of each box's class in ``class_names``.
        class_names: the names of the classes that were registered when ``detect`` ran.
    """

    boxes_xyxy: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    class_names: list[str] = field(default_factory=list)
    raw_scores: np.ndarray | None = None  # the model's own scores where ``scores`` are calibrated, else None

    def __len__(self) -> int:
        return len(self.scores)

    @property
    def names(self) -> list[str]:
        """The class name of each detection, [D]."""
        return [self.class_names[i] for i in self.labels.tolist()]

    def __repr__(self) -> str:
        return f"Detections({len(self)} boxes, classes={self.class_names})"

    def to_json(self, track_ids: Sequence[int] | None = None) -> list[dict]:
        """The one JSON shape of detections (``airdet detect``'s JSONL lines, the console's answers): per box
        ``{"box": [x1, y1, x2, y2], "score": s, "name": n}`` (pixels to 0.01, scores to 1e-4), with ``"raw_score"``
        where the scores are calibrated and ``"track_id"`` where ``track_ids`` [D] are given."""
        out = []
        for i, (box, score, name) in enumerate(zip(self.boxes_xyxy.tolist(), self.scores.tolist(), self.names)):
            d = {"box": [round(v, 2) for v in box], "score": round(score, 4), "name": name}
            if self.raw_scores is not None:
                d["raw_score"] = round(float(self.raw_scores[i]), 4)
            if track_ids is not None:
                d["track_id"] = int(track_ids[i])
            out.append(d)
        return out


@dataclass
class NegativeInputs:
    """The negatives one detection scores (``AirDet.score_negatives``): regions marked as looking like a class but
    not being it, each scored on the classes' own detections, never run as a class of its own.

    Attributes:
        roi: [M, C5, a, a] each negative's one-shot ROI prototype (``ClassPrototypes.roi`` of its encoding).
        guards: [M] int64, the class index each negative guards (-1: every class).
        slack: [M] float32 logits added to each negative's logit before it is compared with the class's (the rule's
            margin and the negative's offset, ``airdet.classes.negatives``).
    """

    roi: Array
    guards: Array
    slack: Array

    def __len__(self) -> int:
        return self.roi.shape[0]


@dataclass
class ClassPrototypes:
    """Encoded supports of N classes, the only per-class state the model needs at inference.

    The tensors are torch tensors in the PyTorch engines and numpy arrays in the torch-free ONNX runtime
    (``airdet.runtime.onnx_detector``); ``index`` and ``cat`` serve both, ``to`` and ``detach`` torch only.

    Attributes:
        rpn_kernels: level name -> [N, C_l], the support vector of each class for SCS (or A-RPN's res4 attention).
        roi: [N, C5, a, a] the aggregated prototype (GLR or mean) used by the relation head and PRE.
    """

    rpn_kernels: dict[str, Array]
    roi: Array

    def __len__(self) -> int:
        return self.roi.shape[0]

    def index(self, idx: Array | list[int]) -> ClassPrototypes:
        if isinstance(self.roi, np.ndarray):
            idx = np.asarray(idx, dtype=np.int64)
        else:
            import torch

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
        if isinstance(items[0].roi, np.ndarray):
            cat = np.concatenate
        else:
            import torch

            cat = torch.cat
        return ClassPrototypes({k: cat([p.rpn_kernels[k] for p in items]) for k in keys},
                               cat([p.roi for p in items]))

    def numpy(self) -> ClassPrototypes:
        """The same prototypes as float32 numpy arrays (a bank file's and the ONNX graphs' form)."""
        def arr(v: Array) -> np.ndarray:
            return v if isinstance(v, np.ndarray) else v.detach().float().cpu().numpy()
        return ClassPrototypes({k: arr(v) for k, v in self.rpn_kernels.items()}, arr(self.roi))

    def torch(self, device: object = "cpu") -> ClassPrototypes:
        """The same prototypes as torch tensors on ``device``."""
        import torch

        def ten(v: Array) -> Tensor:
            return (torch.from_numpy(np.ascontiguousarray(v)) if isinstance(v, np.ndarray) else v).to(device)
        return ClassPrototypes({k: ten(v) for k, v in self.rpn_kernels.items()}, ten(self.roi))


def check_box(box: Sequence[float], height: int, width: int, what: str) -> np.ndarray:
    """A support box, validated against its image: [4] float64 XYXY in pixels.

    Raises:
        ValueError: not 4 finite numbers, zero area, or outside the ``width`` x ``height`` image (``what`` names
            the input in the message).
    """
    try:
        b = np.asarray(box, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what}: a box must be 4 numbers [x1, y1, x2, y2], got {str(box)[:80]}") from e
    if b.shape != (4,) or not np.isfinite(b).all():
        raise ValueError(f"{what}: a box must be 4 finite numbers [x1, y1, x2, y2], got {box!r}")
    x1, y1, x2, y2 = b
    if x2 <= x1 or y2 <= y1:
        raise ValueError(f"{what}: box {b.tolist()} has zero area (need x2 > x1 and y2 > y1)")
    if x1 < 0 or y1 < 0 or x2 > width or y2 > height:
        raise ValueError(f"{what}: box {b.tolist()} lies outside the {width}x{height} image")
    return b


MAX_NAME_LENGTH = 200


def check_class_name(name: object) -> str:
    """The one rule for class names (API, CLI, console, ROS node): a string of 1 to ``MAX_NAME_LENGTH`` characters,
    printable (no control, format or unassigned characters, no surrogates from undecodable bytes), without
    leading or trailing spaces. Returns it; raises ValueError naming what is wrong."""
    import unicodedata

    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"class name must be a non-empty string, got {str(name)[:80]!r}")
    if len(name) > MAX_NAME_LENGTH:
        raise ValueError(f"class name of {len(name)} characters; at most {MAX_NAME_LENGTH}")
    if name != name.strip():
        raise ValueError(f"class name {name[:80]!r} starts or ends with white space")
    bad = [c for c in name if unicodedata.category(c).startswith("C")]
    if bad:
        raise ValueError(f"class name {name[:80]!r} holds a control or unprintable character ({bad[0]!r})")
    return name


def check_score_threshold(score_threshold: float) -> float:
    """A detection score threshold: a number in [0, 1] (scores are probabilities). Raises ValueError otherwise."""
    try:
        t = float(score_threshold)
    except (TypeError, ValueError) as e:
        raise ValueError(f"score_threshold must be a number in [0, 1], got {score_threshold!r}") from e
    if not math.isfinite(t) or not 0.0 <= t <= 1.0:
        raise ValueError(f"score_threshold must be a number in [0, 1], got {score_threshold!r}")
    return t
