"""In-process live bus: the latest estimate of each drive, coalesced per browser.

Publishing never waits and never queues without bound. Each subscriber holds
the newest estimate per drive that it has not been sent yet. Its sender
(``routes/live.py``) takes them all at most every ``interval_s``, in one
message. A busy fleet (hundreds of drives, each batch publishing) thus costs a
browser one message per tick, and a slow browser gets coarser updates rather
than a growing backlog. One whose send stalls beyond a timeout is dropped.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import Any


@dataclass(eq=False)
class Subscriber:
    drives: frozenset[str] | None  # None: the whole fleet
    pending: dict[str, dict[str, Any]] = field(default_factory=dict)  # drive id -> estimate
    alarms_changed: bool = False
    ready: asyncio.Event = field(default_factory=asyncio.Event)

    def wants(self, drive_id: str) -> bool:
        return self.drives is None or drive_id in self.drives

    def take(self) -> dict[str, Any]:
        """The message for the browser: every pending estimate, in drive id order."""
        msg = {"type": "estimates", "estimates": [self.pending[k] for k in sorted(self.pending)],
               "alarms_changed": self.alarms_changed}  # fmt: skip
        self.pending = {}
        self.alarms_changed = False
        self.ready.clear()
        return msg


class LiveHub:
    def __init__(self) -> None:
        self._subs: set[Subscriber] = set()

    def subscribe(self, drives: frozenset[str] | None) -> Subscriber:
        sub = Subscriber(drives)
        self._subs.add(sub)
        return sub

    def unsubscribe(self, sub: Subscriber) -> None:
        self._subs.discard(sub)

    def wants(self, drive_id: str) -> bool:
        """Whether anyone subscribes to ``drive_id`` (build no message for nobody)."""
        return any(s.wants(drive_id) for s in self._subs)

    def publish(
        self, drive_id: str, estimate: dict[str, Any], alarms_changed: bool = False
    ) -> None:
        """Replace the drive's pending estimate for every subscriber to it; never blocks."""
        for sub in self._subs:
            if sub.wants(drive_id):
                sub.pending[drive_id] = estimate
                sub.alarms_changed |= alarms_changed
                sub.ready.set()

    @property
    def subscribers(self) -> int:
        return len(self._subs)
