"""The classes a detector holds at run time, in registration order: their prototypes, shots, support crops,
negatives and calibrations, behind one lock. Reads get consistent copies; ``state`` / ``restore`` put everything
back as one, which is how every change is made all or nothing."""
from __future__ import annotations

import dataclasses
import threading
from typing import Any

import numpy as np

from ..structures import ClassPrototypes, check_class_name
from .entries import BankEntry, CalibrationState, DetectionSet, Negatives, StoreState, SupportCrops


class ClassStore:
    """Named classes, in registration order (= the label order of detections). All changes take a lock.

    Each class holds an encoding of its supports: a ClassPrototypes for a detector (which ``snapshot`` and
    ``detection_set`` stack), or whatever a classical baseline keeps (``items`` serves those).
    """

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._items: dict[str, BankEntry] = {}
        self._shared: Negatives | None = None
        self.calibration = CalibrationState()
        self._snapshot: tuple[list[str], ClassPrototypes | None] | None = None
        self._detection_set: DetectionSet | None = None

    @property
    def names(self) -> list[str]:
        with self._lock:
            return list(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, name: str) -> bool:
        return name in self._items

    def check_new(self, name: str, replace: bool = False) -> None:
        """Raise ValueError unless ``name`` is a valid class name that may be added (call before encoding)."""
        check_class_name(name)
        if not replace and name in self._items:
            raise ValueError(f"class {name!r} is already registered; pass replace=True to replace it")

    def entry(self, name: str) -> BankEntry:
        """The class ``name``; KeyError naming the registered classes when there is none."""
        with self._lock:
            if name not in self._items:
                raise KeyError(f"no class named {name!r}; registered: {list(self._items)}")
            return self._items[name]

    def add(self, name: str, prototype: Any, shots: int, replace: bool = False,
            supports: SupportCrops | None = None, negatives: Negatives | None = None,
            calibration: float | None = None) -> None:
        with self._lock:
            self.check_new(name, replace)
            self._items[name] = BankEntry(name, prototype, shots, supports, negatives, calibration)
            self._changed()

    def set_calibration(self, name: str, calibration: float | None) -> None:
        with self._lock:
            self._items[name] = dataclasses.replace(self.entry(name), calibration=calibration)
            self._changed()

    def _changed(self) -> None:
        self._snapshot = None
        self._detection_set = None

    @property
    def shared_negatives(self) -> Negatives | None:
        """The negatives that guard every class (None: none)."""
        return self._shared

    def set_negatives(self, name: str | None, negatives: Negatives | None) -> None:
        """Replace the negatives of class ``name`` (None: the shared ones that guard every class)."""
        with self._lock:
            if name is None:
                self._shared = negatives
            else:
                self._items[name] = dataclasses.replace(self.entry(name), negatives=negatives)
            self._changed()

    def detection_set(self) -> DetectionSet | None:
        """The classes and every negative stacked for one engine run (None: no class), cached until a change."""
        with self._lock:
            if self._detection_set is None:
                names, stacked = self.snapshot()
                if stacked is None:
                    return None
                parts, guards, offsets = [], [], []
                for i, e in enumerate(self._items.values()):
                    if e.negatives is not None and len(e.negatives):
                        parts.append(e.negatives.prototypes)
                        guards += [i] * len(e.negatives)
                        offsets.append(e.negatives.gaps())
                if self._shared is not None and len(self._shared):
                    parts.append(self._shared.prototypes)
                    guards += [-1] * len(self._shared)
                    offsets.append(self._shared.gaps())
                calibration = np.asarray([e.calibration or 0.0 for e in self._items.values()], np.float64)
                self._detection_set = DetectionSet(list(names), stacked, ClassPrototypes.cat(parts) if parts else None,
                                                   np.asarray(guards, dtype=np.int64), calibration,
                                                   np.concatenate(offsets) if offsets else np.zeros(0))
            return self._detection_set

    def items(self) -> list[tuple[str, Any, int]]:
        """A consistent copy of (name, prototype or encoding, shots), in registration order."""
        with self._lock:
            return [(e.name, e.prototype, e.shots) for e in self._items.values()]

    def entries(self) -> list[BankEntry]:
        """A consistent copy of every entry, in registration order."""
        with self._lock:
            return list(self._items.values())

    def remove(self, name: str) -> None:
        with self._lock:
            self.entry(name)
            del self._items[name]
            self._changed()

    def snapshot(self) -> tuple[list[str], ClassPrototypes | None]:
        """(names, prototypes stacked over classes), cached until the next change."""
        with self._lock:
            if self._snapshot is None:
                names = list(self._items)
                stacked = ClassPrototypes.cat([e.prototype for e in self._items.values()]) if names else None
                self._snapshot = (names, stacked)
            return self._snapshot

    def replace_all(self, entries: list[BankEntry], shared: Negatives | None | str = "keep") -> None:
        """Make ``entries`` the classes (and ``shared`` the shared negatives, unless "keep")."""
        with self._lock:
            self._items = {e.name: e for e in entries}
            if not isinstance(shared, str):
                self._shared = shared
            self._changed()

    def state(self) -> StoreState:
        """Everything held (classes, shared negatives, the calibration state), to put back with ``restore``."""
        with self._lock:
            return StoreState(tuple(self._items.values()), self._shared, dataclasses.replace(self.calibration))

    def restore(self, state: StoreState) -> None:
        with self._lock:
            self.replace_all(list(state.entries), shared=state.shared)
            self.calibration = dataclasses.replace(state.calibration)
