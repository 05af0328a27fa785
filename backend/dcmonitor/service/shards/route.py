"""One process of a sharded embedded service: its drives applied here, the others' asked of
their owners.

Every process serves every request (the kernel hands connections to any of them). A
batch of a drive this process owns goes to its fleet as in the single process; one of
another's is checked as far as it can be without the drive's state, then sent to the
owner, which applies and commits it before answering: the ack means what it means in
one process. Commands about a drive (waveform, declare cold, raw samples, reconfigure,
commission, delete) go to its owner through :attr:`Fleet.command`. Each owner tells the
others its drives' new estimates (together, every ``LIVE_NOTICE_S``) and every change
of a drive, so that fleet-wide views, the live push and the metrics of any
process show the whole fleet.
"""

from __future__ import annotations

import asyncio
import json
import logging
from typing import Any

from dcmonitor.estimation.estimator import InvalidSamplesError
from dcmonitor.service import ingest
from dcmonitor.service.batch import Batch, encode_binary, parse_binary
from dcmonitor.service.fleet import Fleet
from dcmonitor.service.raw_buffer import SpanError
from dcmonitor.service.refusals import DriveExists, DriveNotFound, TimeWentBack
from dcmonitor.service.schemas import Estimate, IngestAck
from dcmonitor.service.shards.mesh import Mesh, PeerUnavailable
from dcmonitor.service.store import StoreError

log = logging.getLogger("dcmonitor.shards")
#: How often a process tells the others its drives' new estimates, s (the live push
#: sends at most every ``live_interval_s``, 0.5 s by default).
LIVE_NOTICE_S = 0.05

#: The refusals that cross from an owner to the process that asked, by name.
_REFUSALS: dict[str, type[Exception]] = {
    "InvalidSamplesError": InvalidSamplesError, "TimeWentBack": TimeWentBack,
    "StoreError": StoreError, "SpanError": SpanError, "DriveExists": DriveExists,
    "ValueError": ValueError,
}  # fmt: skip


def _error(e: Exception) -> dict[str, Any]:
    if isinstance(e, DriveNotFound):
        return {"kind": "DriveNotFound"}
    if isinstance(e, SpanError):
        return {"kind": "SpanError", "field": e.field, "message": str(e)}
    for name, cls in _REFUSALS.items():
        if isinstance(e, cls):
            return {"kind": name, "message": str(e)}
    raise e


def _raise(error: dict[str, Any], drive_id: str) -> None:
    kind = error.get("kind", "")
    if kind == "DriveNotFound":
        raise DriveNotFound(drive_id)
    if kind == "SpanError":
        raise SpanError(error["field"], error["message"])
    if kind == "DriveExists":
        raise DriveExists(drive_id)
    cls = _REFUSALS.get(kind)
    if cls is None:
        raise StoreError(f"the drive's process failed: {error.get('message', kind)}")
    raise cls(error["message"])


class ShardRouter:
    """The ingestor of a sharded process (what the transports hand batches to), its
    fleet's command and change hooks, and the server of its peers' requests."""

    def __init__(self, fleet: Fleet, max_batch_samples: int) -> None:
        self.fleet, self._max_batch = fleet, max_batch_samples
        self.mesh: Mesh | None = None
        self._live: dict[str, tuple[Estimate, bool]] = {}
        self._flush_scheduled = False

    def attach(self, mesh: Mesh) -> None:
        self.mesh = mesh
        f = self.fleet
        f.owns, f.route, f.remote = mesh.owns, True, {}
        f.command, f.on_change, f.on_estimate = self.command, self._changed, self._estimated

    # --- the Ingestor the transports use -------------------------------------------------

    async def exists(self, drive_id: str) -> bool:
        if self.fleet.has(drive_id):
            return True
        # Created by another process a moment ago (its notice on the way): the store says.
        await self.fleet.refresh(drive_id)
        return self.fleet.has(drive_id)

    def check(self, drive_id: str, batch: Batch, after_t: float | None = None) -> None:
        if self.fleet.owns is not None and self.fleet.owns(drive_id):
            self.fleet.check(drive_id, batch, after_t)
        else:
            ingest.check_stateless(batch, self._max_batch, after_t)

    async def precheck(self, batches: list[tuple[str, Batch]]) -> None:
        """The seq and time order of the batches of drives owned elsewhere, asked of their
        owners (one request each) before any batch of the body is applied."""
        assert self.mesh is not None
        by_owner: dict[int, list[list[Any]]] = {}
        first: dict[str, float | None] = {}
        for drive_id, b in batches:
            if drive_id in first or self.mesh.owns(drive_id):
                first.setdefault(drive_id, None)
                continue
            first[drive_id] = b.t0
            by_owner.setdefault(self.mesh.owner(drive_id), []).append([drive_id, b.seq, b.t0])
        for owner, items in by_owner.items():
            head, _ = await self._ask(owner, {"op": "check", "items": items})
            if "error" in head:
                _raise(head["error"], head.get("drive", ""))

    def count_rejected(self, reason: str) -> None:
        self.fleet.count_rejected(reason)

    async def ingest(self, drive_id: str, batch: Batch, transport: str = "http") -> IngestAck:
        assert self.mesh is not None
        if self.mesh.owns(drive_id):
            return await self.fleet.ingest(drive_id, batch, transport)
        return IngestAck.model_validate_json(await self._forward(drive_id, batch, transport))

    async def ingest_json(self, drive_id: str, batch: Batch, transport: str = "http") -> bytes:
        """:meth:`ingest` for an HTTP answer: the owner's JSON passed on as it came."""
        assert self.mesh is not None
        if self.mesh.owns(drive_id):
            return await self.fleet.ingest_json(drive_id, batch, transport)
        return await self._forward(drive_id, batch, transport)

    async def _forward(self, drive_id: str, batch: Batch, transport: str) -> bytes:
        """The batch applied by the drive's owner: its ack (JSON) or its refusal raised."""
        assert self.mesh is not None
        head, body = await self._ask(self.mesh.owner(drive_id),
                                     {"op": "ingest", "drive": drive_id, "transport": transport},
                                     encode_binary(batch))  # fmt: skip
        if "error" in head:
            _raise(head["error"], drive_id)
        return body

    # --- the fleet's hooks -----------------------------------------------------------------

    async def command(self, drive_id: str, request: dict[str, Any]) -> dict[str, Any]:
        assert self.mesh is not None
        head, body = await self._ask(self.mesh.owner(drive_id),
                                     {"op": "command", "drive": drive_id},
                                     json.dumps(request).encode())  # fmt: skip
        if "error" in head:
            _raise(head["error"], drive_id)
        result: dict[str, Any] = json.loads(body)
        return result

    async def _changed(self, drive_id: str) -> None:
        """Every other process follows the drive's record before the change is answered:
        the next request about it, on any connection, finds it as it now is."""
        assert self.mesh is not None
        for peer in self.mesh.peers:
            try:
                await self.mesh.request(peer, {"op": "changed", "drive": drive_id})
            except PeerUnavailable as e:  # it reads the store when it starts again
                log.warning("process %d not told of drive %s: %s", peer, drive_id, e)

    def announce_loaded(self) -> None:
        """Tell the other processes the estimates this one restored from its drives'
        checkpoints, once all serve: a drive that gets no batch after a restart is
        otherwise unknown to them (the fleet page, OPC UA and the fleet's forecasts on
        another process would show it without data)."""
        f = self.fleet
        for drive_id in f.ids():
            if f.owns is None or not f.owns(drive_id):
                continue
            try:
                rt = f.runtime(drive_id)
                if rt.lock.locked():  # a batch a peer forwarded: it tells its own estimate
                    continue
                est = rt.estimate()
            except Exception as e:  # noqa: BLE001 (a notice missed is not worth a start)
                log.warning("drive %s: restored estimate not told: %s", drive_id, e)
                continue
            if est is not None:
                self._estimated(drive_id, est, False)

    def _estimated(self, drive_id: str, est: Estimate, alarms_changed: bool) -> None:
        """Queue the estimate for the other processes: sent every ``LIVE_NOTICE_S``, the
        newest of each drive, together (a notice per batch would wake the other process
        for each, and cost more than the batch's forwarding)."""
        old = self._live.get(drive_id)
        self._live[drive_id] = (est, alarms_changed or (old is not None and old[1]))
        if not self._flush_scheduled:
            self._flush_scheduled = True
            asyncio.get_running_loop().call_later(LIVE_NOTICE_S, self._flush)

    def _flush(self) -> None:
        self._flush_scheduled = False
        pending, self._live = self._live, {}
        if not pending or self.mesh is None:
            return
        parts = [est.model_dump_json().encode() for est, _ in pending.values()]
        head = {"op": "live", "drives": list(pending), "sizes": [len(p) for p in parts],
                "alarms": [changed for _, changed in pending.values()]}  # fmt: skip
        self.mesh.notify_all(head, b"".join(parts))

    async def _ask(self, owner: int, head: dict[str, Any],
                   body: bytes = b"") -> tuple[dict[str, Any], bytes]:  # fmt: skip
        assert self.mesh is not None
        try:
            return await self.mesh.request(owner, head, body)
        except PeerUnavailable as e:
            raise StoreError(f"process {owner} of the service: {e}") from e

    # --- the peers' requests ------------------------------------------------------------------

    async def handle(self, head: dict[str, Any], body: bytes) -> tuple[dict[str, Any], bytes]:
        op = head.get("op")
        drive_id = head.get("drive", "")
        try:
            if op == "ingest":
                await self.fleet.adopt(drive_id)
                return {}, await self.fleet.ingest_json(drive_id, parse_binary(body),
                                                        head["transport"])  # fmt: skip
            if op == "check":
                for drive_id, seq, t0 in head["items"]:
                    rt = await self.fleet.adopt(drive_id)
                    ingest.check_order(rt, seq, t0)
                return {}, b""
            if op == "command":
                result = await self.fleet.serve_command(drive_id, json.loads(body))
                return {}, json.dumps(result).encode()
            if op == "live":
                self._take_live(head, body)
                return {}, b""
            if op == "changed":
                await self.fleet.refresh(drive_id)
                return {}, b""
            if op == "counters":
                metrics = self.fleet.metrics
                samples = [] if metrics is None else metrics.counter_samples()
                return {}, json.dumps(samples).encode()
        except Exception as e:  # a refusal goes back to the asking process as such
            return {"error": _error(e), "drive": drive_id}, b""
        return {"error": {"kind": "ValueError", "message": f"op: unknown {op!r}"}}, b""

    def _take_live(self, head: dict[str, Any], body: bytes) -> None:
        f = self.fleet
        assert f.remote is not None
        at = 0
        for drive_id, size, changed in zip(head["drives"], head["sizes"], head["alarms"],
                                           strict=True):  # fmt: skip
            raw = body[at : at + size]
            at += size
            if not f.has(drive_id):
                continue
            f.remote[drive_id] = raw  # decoded when read
            if f.live.wants(drive_id):
                f.live.publish(drive_id, json.loads(raw), alarms_changed=changed)

    async def gather_counters(self) -> list[list[Any]]:
        """The counters of every other process, for one ``/metrics`` of the whole service."""
        assert self.mesh is not None
        out: list[list[Any]] = []
        for peer in self.mesh.peers:
            _, body = await self._ask(peer, {"op": "counters"})
            out.extend(json.loads(body))
        return out
