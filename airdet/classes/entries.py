"""What the run-time classes are made of: a class's support crops, its negatives, one bank entry, and what one
detection run feeds the engine. Plain dataclasses over numpy (or torch) arrays; nothing here imports torch."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..defaults import CALIBRATION_BACKGROUND_RATE
from ..structures import ClassPrototypes


@dataclass
class SupportCrops:
    """The support crops a class was encoded from: what the model was given.

    Attributes:
        crops: [K, S, S, 3] uint8 RGB square crops (context margin and zero padding included).
        boxes: [K, 4] float32 XYXY boxes in crop pixels.
    """

    crops: np.ndarray
    boxes: np.ndarray


@dataclass
class Negatives:
    """Regions that look like a class but are not (``ClassRegistry.add_negatives``): each encoded alone, as a
    one-shot prototype, and kept with its crop so that an operator can see what was marked.

    Attributes:
        prototypes: M one-shot encodings (ClassPrototypes with M rows).
        crops: the M crops and boxes they were encoded from.
        offsets: [M] float64 >= 0, how far (in logits) each negative fell short of its class on the region it was
            marked on, as much as is made up (``negative_offset``; ``negative_inputs`` adds it to the negative's
            logit, so the negative beats its class there); None: zeros.
    """

    prototypes: ClassPrototypes
    crops: SupportCrops
    offsets: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.prototypes)

    def gaps(self) -> np.ndarray:
        """The [M] offsets (zeros where none were measured)."""
        return np.zeros(len(self)) if self.offsets is None else np.asarray(self.offsets, np.float64)

    def keep_last(self, m: int) -> Negatives:
        """The newest ``m`` negatives (a full set drops its oldest first)."""
        idx = list(range(max(len(self) - m, 0), len(self)))
        return Negatives(self.prototypes.index(idx), SupportCrops(self.crops.crops[idx], self.crops.boxes[idx]),
                         self.gaps()[idx])

    @staticmethod
    def cat(parts: list[Negatives]) -> Negatives:
        return Negatives(ClassPrototypes.cat([n.prototypes for n in parts]),
                         SupportCrops(np.concatenate([n.crops.crops for n in parts]),
                                      np.concatenate([np.asarray(n.crops.boxes, np.float32) for n in parts])),
                         np.concatenate([n.gaps() for n in parts]))


@dataclass
class BankEntry:
    """One class of a bank: its prototype (or a baseline's encoding), shot count, optional support crops, and the
    negatives that guard it."""

    name: str
    prototype: Any
    shots: int
    supports: SupportCrops | None = None
    negatives: Negatives | None = None
    calibration: float | None = None  # the class's logit shift (ClassRegistry.calibrate); None: not calibrated


@dataclass
class DetectionSet:
    """What a detection run feeds the engine: the classes' prototypes, and every negative, scored on the detections
    of the classes it guards (``airdet.classes.negatives``: it takes none of their proposals or places).

    Attributes:
        names: the N class names (labels 0..N-1).
        prototypes: the N classes.
        negatives: the M negatives (None: none); the engine reads their ROI prototypes.
        guards: [M] int64, the class each negative guards (-1: every class).
        calibration: [N] float64, each class's logit shift (0 where not calibrated).
        offsets: [M] float64, each negative's offset (``Negatives.offsets``).
    """

    names: list[str]
    prototypes: ClassPrototypes
    negatives: ClassPrototypes | None
    guards: np.ndarray
    calibration: np.ndarray
    offsets: np.ndarray = field(default_factory=lambda: np.zeros(0))


def as_array(t: Any) -> np.ndarray:
    """A torch tensor or array -> a C-contiguous numpy array (bank files are written and read as numpy, so the
    torch-free runtime reads and writes the same files)."""
    if hasattr(t, "detach"):
        t = t.detach().cpu().numpy()
    return np.ascontiguousarray(t)


@dataclass
class CalibrationState:
    """How a detector's scores are calibrated (``ClassRegistry.calibrate``), beside the per-class shifts.

    Attributes:
        on: report calibrated scores (the model's own stay in ``Detections.raw_scores``).
        background: frames of the place holding none of the classes, kept by ``calibrate(background=...)`` for
            classes changed later (in memory, not in the bank); None: calibrate from the shots.
        ignore: per frame, the [R, 4] XYXY regions that are no false alarm (R may be 0).
        rate: false alarms per background frame allowed at the default threshold.
    """

    on: bool = False
    background: list[np.ndarray] | None = None
    ignore: list[np.ndarray] | None = None
    rate: float = CALIBRATION_BACKGROUND_RATE


@dataclass(frozen=True)
class StoreState:
    """Everything a class store holds, to put back as one (``ClassStore.state`` / ``restore``): what makes a change
    all or nothing."""

    entries: tuple[BankEntry, ...]
    shared: Negatives | None
    calibration: CalibrationState
