"""A scale-out worker (``dcmonitor worker``): owns stream partitions by lease and applies
their batches in stream order, exactly once.

- **Leases.** Each worker keeps ``w-<id>`` in the lease bucket and takes partitions whose
  ``p<k>`` key is free until it holds its share (``ceil(partitions / live workers)``),
  giving back what is above it when workers join. A lease not renewed within ``lease_s``
  expires and another worker takes the partition.
- **Fencing.** The lease's revision in the bucket is the epoch. Taking a partition
  records the epoch in PostgreSQL; every commit moves the partition's stream position
  only where that epoch still owns it, in the batch's own transaction. A worker that
  lost its lease without knowing it (paused, cut off) therefore cannot commit.
- **Exactly once.** History, checkpoint and the stream position commit together; a
  partition resumes after the position, from the checkpoints of its drives. A
  republished batch is dropped by the stream (message id) or, later, by the drive's seq.
- **A stream made anew.** A NATS server that lost its files makes the stream and the
  lease bucket anew, numbering from 1 again. PostgreSQL records each partition's stream
  by its identity (:func:`bus.stream_identity`), and a partition recorded for another
  starts afresh at position and epoch 0 when taken: nothing of the new stream skipped,
  no claim fenced for good. Commits are fenced by the identity with the epoch, since the
  new bucket's revisions repeat the old one's. Running workers make the stream and the
  bucket anew at a failed lease round (and nodes at a publish no stream takes). Batches
  the old stream held and no worker had applied are lost with its files (their ack
  meant "durable in the stream").
- **Order.** A partition's batches are applied one after another in stream order;
  partitions run concurrently, their commits grouped.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import socket
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

import anyio.to_thread
import nats.errors
from nats.js import JetStreamContext
from nats.js.api import AckPolicy, ConsumerConfig, DeliverPolicy
from nats.js.errors import KeyWrongLastSequenceError
from nats.js.kv import KeyValue

from dcmonitor.service.batch import binary_header, parse_binary
from dcmonitor.service.fleet import Fleet, outcome
from dcmonitor.service.jetstream import bus
from dcmonitor.service.raw_buffer import SpanError
from dcmonitor.service.refusals import DriveNotFound, refusal
from dcmonitor.service.settings import Settings
from dcmonitor.service.store import DataEvent, Fenced, Store, StoreError, StreamPosition

log = logging.getLogger("dcmonitor.worker")
#: Messages fetched from a partition at a time.
FETCH = 64
#: Wait before a batch that failed (the store, or a bug) is tried again, s.
RETRY_S = 0.5
#: Tries of one batch before it is recorded as refused and skipped.
MAX_FAILURES = 20


@dataclass
class _Owned:
    epoch: int  # the lease's revision when taken
    revision: int  # the lease's latest revision (renewals)
    stream_id: str = ""  # the identity of the stream it was taken on (bus.stream_identity)
    task: asyncio.Task[None] | None = None
    drives: set[str] = field(default_factory=set)
    commands: Any = None  # the subscription to the partition's command subject


class Worker:
    def __init__(self, settings: Settings, store: Store, worker_id: str | None = None) -> None:
        self.settings, self.store = settings, store
        self.id = worker_id or f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self.fleet = Fleet(store, settings.history_resolution_s, settings.waveform_buffer_s,
                           max_batch_samples=settings.max_batch_samples,
                           hot_start_rise_k=settings.hot_start_rise_k,
                           raw_buffer_s=settings.raw_buffer_s)  # fmt: skip
        self.owned: dict[int, _Owned] = {}
        self.applied = 0  # batches committed by this worker (for its log and the tests)
        self._nc: object | None = None

    # -- leases ------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event) -> None:
        s = self.settings
        assert s.nats_url is not None
        nc, js = await bus.connect(s.nats_url, f"dcmonitor-worker-{self.id}")
        self._nc = nc
        kv: KeyValue | None = None
        try:
            await bus.ensure_stream(js, s)
            kv = await bus.leases(js, s.lease_s)

            async def changed(msg: Any) -> None:  # created, reconfigured, deleted elsewhere
                await self.fleet.follow_record(msg.data.decode())

            async def tell(drive_id: str) -> None:  # a calibration recorded here
                await nc.publish(bus.CHANGED, drive_id.encode())

            await nc.subscribe(bus.CHANGED, cb=changed)
            self.fleet.on_change = tell
            me = await kv.put(f"w-{self.id}", b"1")
            log.info("worker %s: started (lease %s s, %d partitions)", self.id, s.lease_s,
                     s.partitions)  # fmt: skip
            while not stop.is_set():
                try:
                    me = await self._tick(js, kv, me)
                except (nats.errors.Error, TimeoutError, KeyWrongLastSequenceError) as e:
                    log.warning("worker %s: lease round failed: %s", self.id, e)
                    try:  # expired, or renewed without our hearing: announce ourselves anew
                        # (the stream and the bucket made anew if NATS lost its files: the
                        # partitions are then taken on the new stream's identity)
                        await bus.ensure_stream(js, s)
                        kv = await bus.leases(js, s.lease_s)
                        me = await kv.put(f"w-{self.id}", b"1")
                    except (nats.errors.Error, TimeoutError) as again:
                        log.warning("worker %s: not registered: %s", self.id, again)
                try:
                    await asyncio.wait_for(stop.wait(), s.lease_s / 3.0)
                except TimeoutError:
                    pass
        finally:  # stopped: the partitions go to the others at once, not after the lease
            for p in list(self.owned):
                await self._give_up(p, kv_release=kv)
            if kv is not None:
                try:
                    await kv.delete(f"w-{self.id}")
                except nats.errors.Error:
                    pass
            await nc.close()

    async def _tick(self, js: JetStreamContext, kv: KeyValue, me: int) -> int:
        me = await kv.update(f"w-{self.id}", b"1", last=me)
        for p, own in list(self.owned.items()):
            if own.task is not None and own.task.done():
                await self._give_up(p, kv_release=kv)  # fenced or failed: let another try
                continue
            try:
                own.revision = await kv.update(f"p{p}", self.id.encode(), last=own.revision)
            except (KeyWrongLastSequenceError, nats.errors.Error):
                log.warning("worker %s: lease on partition %d lost", self.id, p)
                await self._give_up(p, kv_release=None)
        workers = [k for k in await kv.keys() if k.startswith("w-")]
        share = math.ceil(self.settings.partitions / max(1, len(workers)))
        while len(self.owned) > share:  # a worker joined: hand back the highest
            await self._give_up(max(self.owned), kv_release=kv)
        for p in range(self.settings.partitions):
            if len(self.owned) >= share:
                break
            if p in self.owned:
                continue
            try:
                rev = await kv.create(f"p{p}", self.id.encode())
            except KeyWrongLastSequenceError:
                continue  # another worker's
            await self._take(js, p, rev)
        return me

    async def _take(self, js: JetStreamContext, p: int, epoch: int) -> None:
        try:
            stream_id = await bus.stream_identity(js)
            after = await anyio.to_thread.run_sync(self.store.claim_partition, p, self.id,
                                                   epoch, stream_id)  # fmt: skip
        except (StoreError, nats.errors.Error, TimeoutError) as e:
            log.warning("worker %s: partition %d not taken: %s", self.id, p, e)
            return
        own = _Owned(epoch, epoch, stream_id)
        self.owned[p] = own
        own.task = asyncio.create_task(self._consume(js, p, own, after))
        if self._nc is not None:
            own.commands = await self._nc.subscribe(  # type: ignore[attr-defined]
                f"{bus.COMMANDS}.{p}", cb=self._command
            )
        log.info("worker %s: partition %d taken (epoch %d, after stream seq %d)", self.id, p,
                 epoch, after)  # fmt: skip

    async def _give_up(self, p: int, kv_release: KeyValue | None) -> None:
        """Stop applying partition ``p`` (its batch in progress finishes first), forget its
        drives, and with ``kv_release`` free its lease for another worker."""
        own = self.owned.pop(p)
        if own.commands is not None:
            try:
                await own.commands.unsubscribe()
            except nats.errors.Error:
                pass
        if own.task is not None:
            own.task.cancel()
            (outcome,) = await asyncio.gather(own.task, return_exceptions=True)
            if isinstance(outcome, Exception):
                log.error("worker %s: partition %d stopped: %r", self.id, p, outcome)
        await self.fleet.forget(sorted(own.drives))
        if kv_release is not None:
            try:
                await kv_release.delete(f"p{p}", last=own.revision)
            except (KeyWrongLastSequenceError, nats.errors.Error):
                pass  # already another's, or expiring anyway
        log.info("worker %s: partition %d given up", self.id, p)

    # -- applying ----------------------------------------------------------------------
    async def _consume(self, js: JetStreamContext, p: int, own: _Owned, after: int) -> None:
        config = ConsumerConfig(deliver_policy=DeliverPolicy.BY_START_SEQUENCE,
                                opt_start_seq=after + 1, ack_policy=AckPolicy.NONE,
                                inactive_threshold=30.0)  # fmt: skip
        sub = await js.pull_subscribe(bus.subject(p), stream=bus.STREAM, config=config)
        try:
            while True:
                try:
                    msgs = await sub.fetch(FETCH, timeout=1.0)
                except nats.errors.TimeoutError:
                    continue
                for m in msgs:
                    seq = m.metadata.sequence.stream
                    if seq <= after:
                        continue
                    drive_id = (m.headers or {}).get(bus.DRIVE_HEADER, "")
                    own.drives.add(drive_id)
                    await self._apply(drive_id, m.data,
                                      StreamPosition(p, seq, own.epoch, own.stream_id),
                                      bus.created_at(m.headers))  # fmt: skip
                    after = seq
        finally:
            try:
                await sub.unsubscribe()
            except nats.errors.Error:
                pass

    async def _apply(self, drive_id: str, data: bytes, pos: StreamPosition,
                     created_at: float | None = None) -> None:  # fmt: skip
        """Apply one message until it is committed: a store failure is retried, a refusal
        is recorded with the position; :class:`Fenced` ends the partition. ``created_at``:
        the creation time of the drive record it was published for (None: not stated)."""
        failures = 0
        while True:
            try:
                batch = parse_binary(data, drive_id)
                if not await self._same_drive(drive_id, created_at):
                    # Acknowledged for a former drive under this id: recorded, not applied.
                    now = self.fleet.runtime(drive_id).created_at
                    await self._refuse(drive_id, data, pos, 409,
                                       f"published for the drive {drive_id!r} created at "
                                       f"{created_at!r}, deleted since; this one was created "
                                       f"at {now!r}")  # fmt: skip
                    return
                ack = await self.fleet.ingest(drive_id, batch, transport="jetstream",
                                              position=pos)  # fmt: skip
                if ack.duplicate:
                    await self._advance(pos)
                else:
                    self.applied += 1
                    if ack.estimate is not None:
                        await self._publish_live(drive_id, ack.estimate.model_dump_json())
                return
            except Fenced:
                raise
            except DriveNotFound:
                # Forgotten meanwhile (reconfigured elsewhere): adopt it again, unless the
                # drive is gone from the store too.
                if await anyio.to_thread.run_sync(self.store.get_drive, drive_id) is not None:
                    continue
                log.warning("worker %s: batch for the deleted drive %s skipped", self.id,
                            drive_id)  # fmt: skip
                await self._advance(pos)
                return
            except StoreError as e:
                failures += 1
                if failures < MAX_FAILURES:
                    log.warning("worker %s: %s at stream seq %d: %s; retrying", self.id,
                                drive_id, pos.stream_seq, e)  # fmt: skip
                    await asyncio.sleep(RETRY_S)
                    continue
                # The same write refused again and again: record it and go on, rather than
                # stop every drive of the partition behind it.
                await self._refuse(drive_id, data, pos, 503, f"not committed: {e}")
                return
            except Exception as e:
                why = refusal(e)
                if why is None and not isinstance(e, ValueError):
                    failures += 1  # a bug met by this batch: it must not stop the partition
                    log.exception("worker %s: %s at stream seq %d failed", self.id, drive_id,
                                  pos.stream_seq)  # fmt: skip
                    if failures < MAX_FAILURES:
                        await asyncio.sleep(RETRY_S)
                        continue
                    why = (500, f"internal error: {type(e).__name__}: {e}", "")
                await self._refuse(drive_id, data, pos, why[0] if why else 422,
                                   why[1] if why else str(e))  # fmt: skip
                return

    async def _same_drive(self, drive_id: str, created_at: float | None) -> bool:
        """Whether the drive's record is the one a batch was published for, its runtime
        adopted for that record. On a mismatch the store decides (the notice of a change
        may have been missed, and the creation times come from the nodes' clocks): a
        runtime of another record is dropped and the record adopted; a batch for another
        record than the store's is a former drive's. :class:`DriveNotFound` if there is
        none."""
        rt = await self.fleet.adopt(drive_id)
        if created_at is None or rt.created_at == created_at:
            return True
        rec = await anyio.to_thread.run_sync(self.store.get_drive, drive_id)
        if rec is None:
            raise DriveNotFound(drive_id)
        if rec.created_at != created_at:
            return False
        await self.fleet.forget([drive_id])
        return (await self.fleet.adopt(drive_id)).created_at == created_at

    async def _refuse(self, drive_id: str, data: bytes, pos: StreamPosition, status: int,
                      message: str) -> None:  # fmt: skip
        """Skip a batch with a ``batch_refused`` event of its drive, committed with the
        position: acknowledged by an ingest node already, it is never dropped silently."""
        log.warning("worker %s: %s batch at stream seq %d refused: %s", self.id, drive_id,
                    pos.stream_seq, message)  # fmt: skip
        head = binary_header(data)
        detail = {"seq": None if head is None else head[0], "status": status,
                  "message": message, "stream_seq": pos.stream_seq}  # fmt: skip
        t = time.time() if head is None else head[1]
        await self._advance(pos, drive_id, [DataEvent(t, "batch_refused", detail)])

    async def _command(self, msg: Any) -> None:
        """Answer an API node's request about a drive of an owned partition."""
        try:
            request = json.loads(msg.data)
            drive_id = str(request["drive_id"])
            own = self.owned.get(int(msg.subject.rsplit(".", 1)[1]))
            if own is None:
                raise StoreError("the partition is being handed over")
            own.drives.add(drive_id)  # adopted here: forgotten with the partition
            reply: dict[str, Any] = {"result": await self.fleet.serve_command(drive_id, request)}
        except DriveNotFound as e:
            reply = {"error": str(e), "status": 404}
        except SpanError as e:  # a raw span the drive does not hold: the node's 422
            reply = {"error": str(e), "status": 422, "field": e.field}
        except Exception as e:  # noqa: BLE001 (the asking node reports it)
            reply = {"error": f"{type(e).__name__}: {e}", "status": 500}
        try:
            await msg.respond(json.dumps(reply).encode())
        except nats.errors.Error:
            pass  # the asker gave up; it retries

    async def _advance(self, pos: StreamPosition, drive_id: str | None = None,
                       events: list[DataEvent] | None = None) -> None:  # fmt: skip
        write = self.store.position_write(pos, drive_id, events)
        await outcome(self.fleet.commit_write(write))

    async def _publish_live(self, drive_id: str, estimate_json: str) -> None:
        nc = self._nc
        if nc is not None:
            try:
                await nc.publish(f"{bus.LIVE}.{drive_id}", estimate_json.encode())  # type: ignore[attr-defined]
            except nats.errors.Error:
                pass  # live is best effort; the store has it


def run_worker(settings: Settings) -> None:
    """``dcmonitor worker``: run until SIGINT or SIGTERM, then hand the partitions back."""
    import signal

    from dcmonitor.service.app import warm_up_kernels
    from dcmonitor.service.heap import settle
    from dcmonitor.service.store import open_store

    if settings.nats_url is None:
        raise SystemExit("dcmonitor worker: DCMONITOR_NATS_URL is not set")
    store = open_store(settings.database_url)
    warm_up_kernels()
    settle()  # the full garbage collections spaced out, what start-up made frozen

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await Worker(settings, store).run(stop)

    try:
        import uvloop

        uvloop.run(main())
    except ValueError as e:  # a setting that does not fit the stream
        raise SystemExit(f"dcmonitor worker: {e}") from None
    finally:
        store.close()
