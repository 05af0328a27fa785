"""Group commit of the batches the event loop filters.

Every batch is acknowledged only once its transaction is durable, and a
transaction costs far more than its rows: so the batches of one turn of the event
loop are committed together. With an embedded store (``inline_writes``: SQLite)
the loop commits them itself at the end of the turn, a few hundred microseconds
with no thread in between (a hop to a writer thread costs more CPU than the
commit, measured); a networked store's writer thread groups them as they queue.

The loop never waits for another writer of the file: while one is at it (the other
process of a sharded service, the store's own thread), the group waits for the loop's
next turns, joined by what they filter, and after ``BUSY_TURNS`` of them goes to the
store's writer thread, which waits in the loop's stead.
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


#: Turns of the event loop a group waits for a busy store before the writer thread takes it.
BUSY_TURNS = 2


class GroupCommitter:
    """Commits prepared writes (``Store.prepare_batch``) for one event loop."""

    def __init__(self, store: Store) -> None:
        self._store = store
        self._pending: list[tuple[Callable[[Any], Any], asyncio.Future[None]]] = []
        self._busy_turns = 0  # turns the pending writes have found the store busy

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
            if self._store.write_now(pending, block=False):
                self._busy_turns = 0
                return
        except Exception as e:  # noqa: BLE001 (every waiting batch hears of it)
            self._busy_turns = 0
            for _, fut in pending:
                if not fut.done():
                    fut.set_exception(StoreError(f"write failed: {e}"))
            return
        loop = asyncio.get_running_loop()
        self._busy_turns += 1
        if self._busy_turns <= BUSY_TURNS:  # the next turn's batches join them
            self._pending = pending
            loop.call_soon(self._flush)
            return
        self._busy_turns = 0
        self._store.submit_group([(write, _relayed(loop, fut)) for write, fut in pending])


def _relayed(
    loop: asyncio.AbstractEventLoop, fut: asyncio.Future[None]
) -> concurrent.futures.Future[None]:
    """A future for the writer thread whose outcome ``fut`` takes on its loop."""
    relay: concurrent.futures.Future[None] = concurrent.futures.Future()

    def settle(done: concurrent.futures.Future[None]) -> None:
        if fut.done():  # its waiter gave up
            return
        err = done.exception()
        if err is None:
            fut.set_result(None)
        else:
            fut.set_exception(err)

    def to_loop(done: concurrent.futures.Future[None]) -> None:
        try:
            loop.call_soon_threadsafe(settle, done)
        except RuntimeError:  # the loop is closed: nobody waits any more
            pass

    relay.add_done_callback(to_loop)
    return relay
