"""The ingest node's side of scale-out: a checked batch is published to its drive's
partition and acknowledged once the stream holds it.

What an ingest node checks is what needs no drive state: the token and its rights, the
schema, the size and the clock bound, and that the drive exists (cached from the store).
The seq and time order of a drive's batches is the worker's to judge: a batch it refuses
is recorded there and counted, but the gateway's ack has already been sent; the ack
means "durable in the stream" (``IngestAck.stream_seq``).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable

import anyio.to_thread
import nats.errors
from nats.js import JetStreamContext
from nats.js.errors import APIError, NoStreamResponseError

from dcmonitor.service import ingest
from dcmonitor.service.batch import Batch, encode_binary
from dcmonitor.service.jetstream import bus
from dcmonitor.service.metrics import Metrics
from dcmonitor.service.refusals import DriveNotFound
from dcmonitor.service.schemas import IngestAck
from dcmonitor.service.store import Store, StoreError

#: How long a drive found in the store is taken to exist without asking again, s.
KNOWN_S = 30.0
#: How long a publish may wait for the stream's acknowledgement, s.
PUBLISH_TIMEOUT_S = 5.0


class StreamUnavailable(StoreError):
    """The stream did not acknowledge a batch (503: the gateway retries it)."""


class StreamIngest:
    """Publishes batches for ``dcmonitor serve`` in scale-out mode (the ``ingestor`` the
    ingest routes, the WebSocket and MQTT use instead of the fleet)."""

    def __init__(self, js: JetStreamContext, store: Store, partitions: int,
                 max_batch_samples: int,
                 ensure: Callable[[], Awaitable[None]] | None = None) -> None:  # fmt: skip
        """``ensure``: makes the stream (again), for a publish that no stream took."""
        self._js, self._store, self._ensure = js, store, ensure
        self._partitions, self._max_batch = partitions, max_batch_samples
        #: Drives found in the store: when (monotonic s), and their records' creation time.
        self._known: dict[str, tuple[float, float]] = {}
        self._looking: dict[str, asyncio.Future[float | None]] = {}
        self._changes: dict[str, int] = {}  # forget()s per drive: a lookup begun before one
        self._ensuring, self._ensured = asyncio.Lock(), 0
        self.metrics: Metrics | None = None

    async def exists(self, drive_id: str) -> bool:
        return await self._created_at(drive_id) is not None

    async def _created_at(self, drive_id: str) -> float | None:
        """The creation time of the drive's record (epoch s; cached for ``KNOWN_S``), None
        if there is none. One lookup at a time per drive, its waiters resumed in the order
        they came: two batches of a drive that arrive together are published in that
        order."""
        seen = self._known.get(drive_id)
        if seen is not None and time.monotonic() - seen[0] < KNOWN_S:
            return seen[1]
        pending = self._looking.get(drive_id)
        if pending is None:
            pending = asyncio.ensure_future(self._look_up(drive_id))
            self._looking[drive_id] = pending
            pending.add_done_callback(lambda _: self._looking.pop(drive_id, None))
        return await asyncio.shield(pending)

    async def _look_up(self, drive_id: str) -> float | None:
        while True:  # read again if it changed meanwhile (the read may be stale)
            mark = self._changes.get(drive_id, 0)
            rec = await anyio.to_thread.run_sync(self._store.get_drive, drive_id)
            if mark == self._changes.get(drive_id, 0):
                break
        if rec is None:
            self._known.pop(drive_id, None)
            return None
        self._known[drive_id] = (time.monotonic(), rec.created_at)
        return rec.created_at

    async def _ensure_once(self) -> None:
        """The stream made anew, once for the publishes in flight (they wait for it)."""
        assert self._ensure is not None
        seen = self._ensured
        async with self._ensuring:
            if self._ensured == seen:  # not made by another while this one waited
                await self._ensure()
                self._ensured += 1

    def forget(self, drive_id: str) -> None:
        """The drive was created, reconfigured or deleted somewhere: look it up again (a
        lookup under way reads again, its waiters kept in their order)."""
        self._changes[drive_id] = self._changes.get(drive_id, 0) + 1
        self._known.pop(drive_id, None)

    def check(self, drive_id: str, batch: Batch, after_t: float | None = None) -> None:
        ingest.check_stateless(batch, self._max_batch, after_t)

    async def precheck(self, batches: list[tuple[str, Batch]]) -> None:
        """Nothing more: the seq and time order are the workers' to judge."""

    def count_rejected(self, reason: str) -> None:
        if self.metrics is not None:
            self.metrics.rejected.labels(reason).inc()

    async def ingest_json(self, drive_id: str, batch: Batch, transport: str = "http") -> bytes:
        return (await self.ingest(drive_id, batch, transport)).model_dump_json().encode()

    async def ingest(self, drive_id: str, batch: Batch, transport: str = "http") -> IngestAck:
        """Publish one batch; its ack once the stream holds it (a republished one is
        acknowledged as a duplicate, stored once)."""
        t0 = time.perf_counter()
        created = await self._created_at(drive_id)
        if created is None:
            self.count_rejected("unknown_drive")
            raise DriveNotFound(drive_id)
        self.check(drive_id, batch)
        headers = {"Nats-Msg-Id": bus.message_id(drive_id, batch.seq, created),
                   bus.DRIVE_HEADER: drive_id, bus.CREATED_HEADER: repr(created)}  # fmt: skip
        subject = bus.subject(bus.partition_of(drive_id, self._partitions))
        data = encode_binary(batch)
        try:
            try:
                ack = await self._js.publish(subject, data, timeout=PUBLISH_TIMEOUT_S,
                                             stream=bus.STREAM, headers=headers)  # fmt: skip
            except NoStreamResponseError:
                if self._ensure is None:
                    raise
                # No stream takes the subject: NATS lost its files and came back empty.
                # Made anew (the workers claim its partitions afresh), and once more.
                await self._ensure_once()
                ack = await self._js.publish(subject, data, timeout=PUBLISH_TIMEOUT_S,
                                             stream=bus.STREAM, headers=headers)  # fmt: skip
        except (nats.errors.Error, APIError, TimeoutError, ValueError) as e:  # (ValueError:
            self.count_rejected("storage")  # a stream of another partition count there now)
            raise StreamUnavailable(f"stream: {type(e).__name__} {e}".strip()) from e
        if self.metrics is not None:
            self.metrics.ingested(bool(ack.duplicate), batch.size, transport,
                                  time.perf_counter() - t0)  # fmt: skip
        return IngestAck(drive_id=drive_id, seq=batch.seq, accepted=not ack.duplicate,
                         duplicate=bool(ack.duplicate), estimate=None,
                         stream_seq=int(ack.seq))  # fmt: skip
