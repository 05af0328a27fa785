"""Group commit of the batches the event loop filters.

Every batch is acknowledged only once its transaction is durable, and a
transaction costs far more than its rows: so the batches of one turn of the event
loop are committed together. With an embedded store (``inline_writes``: SQLite)
the loop commits them itself at the end of the turn, a few hundred microseconds
with no thread in between (a hop to a writer thread costs more CPU than the
commit, measured); a networked store's writer thread groups them as they queue.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
from collections.abc import Callable
from typing import Any, Union

from dcmonitor.service.store import Store, StoreError

#: A write's outcome: the loop's own future where it commits inline, else the writer
#: thread's (``asyncio.wrap_future`` takes either).
Commit = Union["asyncio.Future[None]", "concurrent.futures.Future[None]"]


class GroupCommitter:
    """Commits prepared writes (``Store.prepare_batch``) for one event loop."""

    def __init__(self, store: Store) -> None:
        self._store = store
        self._pending: list[tuple[Callable[[Any], Any], asyncio.Future[None]]] = []

    def commit(self, write: Callable[[Any], None]) -> Commit:
        """Queue ``write``; the future completes once it is durable (or fails)."""
        if not self._store.inline_writes:
            return self._store.submit(write)
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        if not self._pending:
            loop.call_soon(self._flush)
        self._pending.append((write, fut))
        return fut

    def _flush(self) -> None:
        pending, self._pending = self._pending, []
        try:
            self._store.write_now(pending)
        except Exception as e:  # noqa: BLE001 (every waiting batch hears of it)
            for _, fut in pending:
                if not fut.done():
                    fut.set_exception(StoreError(f"write failed: {e}"))
