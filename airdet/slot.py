"""The newest-frame slot that every live path shares (live sources, the console's stream, the ROS node).

A producer puts frames as fast as they come; the consumer takes the newest when it is ready. A frame not taken
before the next one arrives is replaced and counted as dropped, so latency stays at one detector pass and memory
at one frame whatever the producer's rate.
"""
from __future__ import annotations

import threading
from typing import Generic, TypeVar

T = TypeVar("T")


class FrameSlot(Generic[T]):
    """One slot, newest wins, drops counted, closed cleanly.

    Attributes:
        posted: items put so far (the last put's number).
        dropped: items replaced before anyone took them.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: tuple[int, T] | None = None
        self._full = False
        self._closed = False
        self.posted = 0
        self.dropped = 0

    def put(self, item: T) -> int:
        """Replace the slot's content with ``item`` and wake a waiting taker; returns the item's number (1, 2, ...).
        After ``close`` the item is discarded (not counted)."""
        with self._cond:
            if self._closed:
                return self.posted
            self.posted += 1
            if self._full:
                self.dropped += 1
            self._item, self._full = (self.posted, item), True
            self._cond.notify()
            return self.posted

    def take(self, timeout: float | None = None, poll: float = 0.1) -> tuple[int, T] | None:
        """The newest item and its number, emptying the slot; waits up to ``timeout`` s (None: until an item or ``close``) in
        ``poll``-second steps, which keep Ctrl-C responsive in the main thread. None on time-out or once closed and
        empty."""
        with self._cond:
            waited = 0.0
            while not self._full and not self._closed and (timeout is None or waited < timeout):
                step = poll if timeout is None else min(poll, timeout - waited)
                self._cond.wait(step)
                waited += step
            if not self._full:
                return None
            item, self._item, self._full = self._item, None, False
            return item

    def close(self) -> None:
        """No more items: wakes every taker. An item still in the slot can be taken once."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed
