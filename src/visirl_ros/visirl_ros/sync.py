"""Exact-time synchronisation of several topics (the message_filters ExactTime policy; no rclpy)."""

from __future__ import annotations

from collections import OrderedDict
from typing import Any, Callable


class ExactTimeSync:
    """Calls `callback(*messages)` once every slot has a message with the same stamp (ns).

    Messages are added with `add(slot, stamp_ns, msg)`; stamps older than a completed set are dropped,
    and at most `max_pending` incomplete stamps are kept (oldest dropped first).
    """

    def __init__(self, slots: int, callback: Callable[..., Any], max_pending: int = 64):
        self.slots = slots
        self.callback = callback
        self.max_pending = max_pending
        self._pending: OrderedDict[int, list] = OrderedDict()
        self._last_done = -1
        self.dropped = 0

    def add(self, slot: int, stamp_ns: int, msg: Any) -> None:
        if stamp_ns <= self._last_done:
            self.dropped += 1
            return
        entry = self._pending.get(stamp_ns)
        if entry is None:
            entry = self._pending[stamp_ns] = [None] * self.slots
            while len(self._pending) > self.max_pending:
                self._pending.popitem(last=False)
                self.dropped += 1
        entry[slot] = msg
        if all(m is not None for m in entry):
            for stamp in [s for s in self._pending if s <= stamp_ns]:
                del self._pending[stamp]
            self._last_done = stamp_ns
            self.callback(*entry)

    def reset(self) -> None:
        """Forget pending sets and the last stamp (e.g. after the clock jumped back)."""
        self._pending.clear()
        self._last_done = -1
