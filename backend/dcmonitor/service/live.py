"""In-process live bus: estimate updates fanned out to browser subscribers.

Publishing never waits: each subscriber has a bounded queue, and one that
falls behind (queue full) is dropped — a slow browser never stalls ingest.
Every acknowledged batch publishes its drive's estimate (gateways send 2-10
batches/s); ``min_interval_s`` can thin that, at the cost of skipped updates.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field
from typing import Any

QUEUE_SIZE = 256


@dataclass(eq=False)
class Subscriber:
    drives: frozenset[str] | None  # None: the whole fleet
    queue: asyncio.Queue[dict[str, Any] | None] = field(
        default_factory=lambda: asyncio.Queue(QUEUE_SIZE)
    )
    dropped: bool = False


class LiveHub:
    def __init__(self, min_interval_s: float = 0.0) -> None:
        self._subs: set[Subscriber] = set()
        self._last: dict[str, float] = {}
        self._min = min_interval_s

    def subscribe(self, drives: frozenset[str] | None) -> Subscriber:
        sub = Subscriber(drives)
        self._subs.add(sub)
        return sub

    def unsubscribe(self, sub: Subscriber) -> None:
        self._subs.discard(sub)

    def wants(self, drive_id: str) -> bool:
        """Whether anyone subscribes to ``drive_id`` (build no message for nobody)."""
        return any(s.drives is None or drive_id in s.drives for s in self._subs)

    def publish(self, drive_id: str, message: dict[str, Any], force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last.get(drive_id, -1e9) < self._min:
            return
        self._last[drive_id] = now
        for sub in list(self._subs):
            if sub.drives is not None and drive_id not in sub.drives:
                continue
            try:
                sub.queue.put_nowait(message)
            except asyncio.QueueFull:  # a slow browser: drop it, never wait
                sub.dropped = True
                self._subs.discard(sub)
                while not sub.queue.empty():
                    sub.queue.get_nowait()
                sub.queue.put_nowait(None)

    @property
    def subscribers(self) -> int:
        return len(self._subs)
