"""Requests between the processes of one embedded service, over Unix sockets.

The processes are fixed (started together by :mod:`~dcmonitor.service.shards.supervisor`,
each knowing its index and the count) and every drive belongs to one of them by its id's
hash, so there is no membership or assignment to agree on: a process asks the drive's
owner and waits for its answer. Nothing is queued here: a request is answered only after
the owner has done it (for a batch: committed it), and a peer that does not answer within
``REQUEST_TIMEOUT_S`` is a 503 for the caller, as a store that does not answer is.

A frame is two big-endian ``u32`` (header length, body length), a JSON header and raw
body bytes. Requests carry ``id``; a reply carries ``re`` (the request's id); a frame with
neither is a notice (no reply).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import struct
import time
from collections.abc import Awaitable, Callable, Coroutine
from pathlib import Path
from typing import Any, cast

from dcmonitor.service.jetstream.bus import partition_of

log = logging.getLogger("dcmonitor.shards")

_HEAD = struct.Struct("!II")
#: How long a request waits for the owner's answer, s (a batch's commit included).
REQUEST_TIMEOUT_S = 30.0
#: How long a process waits for a peer that is still starting, s.
CONNECT_WAIT_S = 60.0

#: Serves one request: (header, body) -> (header, body) of the reply; a notice's reply
#: is discarded.
Handler = Callable[[dict[str, Any], bytes], Awaitable[tuple[dict[str, Any], bytes]]]


class PeerUnavailable(ConnectionError):
    """A peer process did not answer (starting, stopped or stuck)."""


def socket_path(run_dir: Path, index: int) -> Path:
    return run_dir / f"shard-{index}.sock"


def shard_of(drive_id: str, count: int) -> int:
    """The index of the process that owns ``drive_id`` (the stream's partition hash)."""
    return partition_of(drive_id, count)


def _frame(header: dict[str, Any], body: bytes) -> bytes:
    h = json.dumps(header, separators=(",", ":")).encode()
    return _HEAD.pack(len(h), len(body)) + h + body


class _Framed(asyncio.Protocol):
    """Frames cut from a connection's bytes as they arrive (no reader task, no copies
    beyond the frame's own); each one is handed to :meth:`frame`."""

    def __init__(self) -> None:
        self.transport: asyncio.Transport | None = None
        self._buf = bytearray()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.Transport, transport)  # uvloop's is not a subclass

    def data_received(self, data: bytes) -> None:
        buf = self._buf
        buf += data
        at = 0
        while len(buf) - at >= _HEAD.size:
            hl, bl = _HEAD.unpack_from(buf, at)
            end = at + _HEAD.size + hl + bl
            if len(buf) < end:
                break
            h0 = at + _HEAD.size
            self.frame(json.loads(buf[h0 : h0 + hl]), bytes(buf[h0 + hl : end]))
            at = end
        if at:
            del buf[:at]

    def frame(self, head: dict[str, Any], body: bytes) -> None:
        raise NotImplementedError

    def send(self, header: dict[str, Any], body: bytes) -> None:
        if self.transport is None or self.transport.is_closing():
            raise PeerUnavailable("connection lost")
        self.transport.write(_frame(header, body))


class _Client(_Framed):
    """This process's end of the connection to one peer: replies handed to its link."""

    def __init__(self, link: _Link) -> None:
        super().__init__()
        self._link = link

    def frame(self, head: dict[str, Any], body: bytes) -> None:
        fut = self._link.waiting.pop(head.get("re", -1), None)
        if fut is not None and not fut.done():
            fut.set_result((head, body))

    def connection_lost(self, exc: Exception | None) -> None:
        self.transport = None
        self._link.lost(PeerUnavailable(f"{self._link.path.name}: connection lost"))


class _Served(_Framed):
    """A peer's connection to this process: each request answered in a task of its own,
    started in arrival order (a slow one, a long batch, holds up no other drive; one
    drive's are kept in order by its lock)."""

    def __init__(self, mesh: Mesh) -> None:
        super().__init__()
        self._mesh = mesh

    def frame(self, head: dict[str, Any], body: bytes) -> None:
        self._mesh.spawn(self._answer(head, body))

    async def _answer(self, head: dict[str, Any], body: bytes) -> None:
        rid = head.get("id")
        try:
            reply, out = await self._mesh.handler(head, body)
        except Exception as e:  # the handler answers refusals itself; this is a bug
            log.exception("shard %d: %s request failed", self._mesh.index, head.get("op"))
            reply, out = {"error": {"kind": "internal", "message": repr(e)}}, b""
        if rid is not None:
            with contextlib.suppress(PeerUnavailable):  # the asker is gone: nobody waits
                self.send({**reply, "re": rid}, out)


def _expire(fut: asyncio.Future[Any], message: str) -> None:
    if not fut.done():
        fut.set_exception(PeerUnavailable(message))


class _Link:
    """The connection to one peer, opened when first needed (and again after a loss).

    Frames leave in the order they were sent, whether the connection was open or not: a
    frame sent before it is open waits with the others in order, so that two batches of
    a drive are never swapped on the way to its owner."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.waiting: dict[int, asyncio.Future[tuple[dict[str, Any], bytes]]] = {}
        self._client: _Client | None = None
        self._pending: list[bytes] = []
        self._opener: asyncio.Future[None] | None = None
        self._next = 0

    def _write(self, frame: bytes, keep: bool = True) -> None:
        """Write ``frame`` now if connected with nothing waiting, else after the frames
        already waiting for the connection (``keep`` False: a notice, dropped then)."""
        c = self._client
        if c is not None and c.transport is not None and not self._pending:
            c.transport.write(frame)
            return
        if keep:
            self._pending.append(frame)
        if self._opener is None or self._opener.done():
            self._opener = asyncio.ensure_future(self._open())

    async def _open(self) -> None:
        loop = asyncio.get_running_loop()
        deadline = time.monotonic() + CONNECT_WAIT_S
        while True:
            try:
                _, c = await loop.create_unix_connection(lambda: _Client(self), str(self.path))
                break
            except OSError as e:
                if time.monotonic() > deadline:
                    self._pending.clear()
                    self.lost(PeerUnavailable(f"{self.path.name}: {e}"))
                    return
                await asyncio.sleep(0.1)
        self._client = c
        pending, self._pending = self._pending, []
        if pending and c.transport is not None:
            c.transport.write(b"".join(pending))

    async def connected(self) -> None:
        """Wait until the peer accepts (it has loaded its drives), up to ``CONNECT_WAIT_S``."""
        if self._client is None:
            if self._opener is None or self._opener.done():
                self._opener = asyncio.ensure_future(self._open())
            await asyncio.shield(self._opener)
        if self._client is None:
            raise PeerUnavailable(f"{self.path.name}: not started")

    def lost(self, error: PeerUnavailable) -> None:
        """The connection is gone (or never came): whoever waits for an answer gets
        ``error``."""
        self._client = None
        for fut in self.waiting.values():
            if not fut.done():
                fut.set_exception(error)
        self.waiting.clear()

    async def request(self, header: dict[str, Any], body: bytes,
                      timeout_s: float) -> tuple[dict[str, Any], bytes]:  # fmt: skip
        self._next += 1
        rid = self._next
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[tuple[dict[str, Any], bytes]] = loop.create_future()
        self.waiting[rid] = fut
        timer = loop.call_later(timeout_s, _expire, fut,
                                f"{self.path.name}: no answer in {timeout_s:.0f} s")  # fmt: skip
        try:
            self._write(_frame({**header, "id": rid}, body))
            return await fut
        finally:
            timer.cancel()
            self.waiting.pop(rid, None)

    def notify(self, header: dict[str, Any], body: bytes) -> None:
        """Send a notice if connected; one to a peer not connected (yet, or any more) is
        dropped, and the connection opened for the next."""
        self._write(_frame(header, body), keep=False)

    def close(self) -> None:
        c = self._client
        if c is not None and c.transport is not None:
            c.transport.close()
        if self._opener is not None:
            self._opener.cancel()


class Mesh:
    """This process's end: a server for its peers' requests and a link to each peer."""

    def __init__(self, run_dir: Path, index: int, count: int, handler: Handler) -> None:
        self.index, self.count = index, count
        self._dir, self.handler = run_dir, handler
        self._links = {k: _Link(socket_path(run_dir, k)) for k in range(count) if k != index}
        self._server: asyncio.AbstractServer | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._owners: dict[str, int] = {}

    def owner(self, drive_id: str) -> int:
        k = self._owners.get(drive_id)
        if k is None:
            if len(self._owners) > 1_000_000:
                self._owners.clear()
            k = self._owners[drive_id] = shard_of(drive_id, self.count)
        return k

    def owns(self, drive_id: str) -> bool:
        return self.owner(drive_id) == self.index

    @property
    def peers(self) -> list[int]:
        return sorted(self._links)

    async def start(self) -> None:
        path = socket_path(self._dir, self.index)
        with contextlib.suppress(FileNotFoundError):
            path.unlink()  # a socket file left by a killed process
        loop = asyncio.get_running_loop()
        self._server = await loop.create_unix_server(lambda: _Served(self), str(path))

    async def wait_for_peers(self) -> None:
        """Until every peer serves its socket, which it opens once it has loaded its drives:
        no process takes requests before all have (a drive created meanwhile would be
        loaded by its owner as one whose checkpoint is missing, and start hot)."""
        for link in self._links.values():
            await link.connected()

    def spawn(self, work: Coroutine[Any, Any, None]) -> None:
        task = asyncio.ensure_future(work)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def request(
        self, peer: int, header: dict[str, Any], body: bytes = b"",
        timeout_s: float = REQUEST_TIMEOUT_S,
    ) -> tuple[dict[str, Any], bytes]:  # fmt: skip
        return await self._links[peer].request(header, body, timeout_s)

    def notify_all(self, header: dict[str, Any], body: bytes = b"") -> None:
        """A notice to every peer connected (never waits; a peer down misses it)."""
        for link in self._links.values():
            link.notify(header, body)

    async def close(self) -> None:
        for link in self._links.values():
            link.close()
        if self._server is not None:
            self._server.close()
        for task in list(self._tasks):
            task.cancel()
