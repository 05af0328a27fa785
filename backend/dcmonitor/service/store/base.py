"""The storage interface: drive configurations, history, checkpoints."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, TypeVar, Union

if TYPE_CHECKING:
    from dcmonitor.service.store.webhooks import Attempt, Delivery, DeliveryRecord, WebhookRecord

T = TypeVar("T")
#: A write's outcome: the writer thread's future, or the event loop's own where the loop
#: commits inline (:meth:`Store.write_now`).
WriteFuture = Union[Future[Any], "asyncio.Future[Any]"]


class StoreError(RuntimeError):
    """The store could not do what was asked (not a client error)."""


class Fenced(StoreError):
    """A stream partition's position was written by a worker that no longer owns it
    (another took it over with a newer epoch): the write is refused whole."""


@dataclass(frozen=True)
class StreamPosition:
    """Where a batch sits in the scale-out stream: partition ``p``, the stream's sequence
    number of its message, and the epoch of the worker's lease on the partition; with the
    identity of the stream the worker claimed it on (``claim_partition``'s ``stream_id``),
    which fences too: epochs of a stream made anew count from 1 again."""

    p: int
    stream_seq: int
    epoch: int
    stream_id: str = ""


@dataclass(frozen=True)
class DriveRecord:
    id: str
    config: dict[str, Any]  # a DriveConfig as JSON-able data
    created_at: float  # epoch s
    updated_at: float  # epoch s


@dataclass(frozen=True)
class HistoryRow:
    """One history row at the history resolution."""

    t: float  # epoch s, end of the interval
    temperature_c: float  # absolute armature temperature, degC
    rise_k: float  # above ambient, K
    speed_rad_s: float
    current_rms_a: float  # over the interval, A
    observable: bool
    #: Standard deviation of the temperature estimate (rise and absolute alike) from the
    #: filter's covariance, K; None for rows stored before it was recorded.
    temperature_sd_k: float | None = None
    #: Fraction of the interval's samples flagged implausible (the estimate held as a
    #: prediction), 1; None for rows stored before it was recorded.
    implausible_fraction: float | None = None


@dataclass(frozen=True)
class AlarmRecord:
    id: int
    drive_id: str
    kind: str  # "temperature" | "current"
    level: str  # "warning" | "trip"
    value: float  # K or A at the last change
    threshold: float  # K or A
    raised_at: float  # epoch s
    cleared_at: float | None  # epoch s; None while active
    acked_by: str | None
    acked_at: float | None  # epoch s


@dataclass(frozen=True)
class AlarmUpdate:
    """A level change of one drive's alarm of one kind, at drive time ``t`` (epoch s)."""

    kind: str
    level: str  # "ok" clears the active alarm
    value: float
    threshold: float
    t: float


#: The events that say where a drive's cold calibration stands (``calibration_status``):
#: few, and kept by the retention.
CALIBRATION_EVENT_KINDS = ("cold_declared", "calibration_armed", "calibration",
                           "calibration_refused", "commissioned")  # fmt: skip


@dataclass(frozen=True)
class DataEvent:
    """Something about a drive's data stream, e.g. a gap: ``kind`` and JSON-able ``detail``."""

    t: float  # epoch s (the drive's samples' time; the server's for an admin's action)
    kind: str  # "seq_gap" | "time_gap" | "data_implausible" | "data_plausible" | "calibration"
    # | "calibration_refused" | "calibration_armed" | "commissioned" | "cold_declared"
    # | "batch_refused"
    detail: dict[str, Any]


@dataclass(frozen=True)
class IngestStats:
    """What has been applied of a drive's batches, committed with its checkpoint."""

    last_seq: int
    batches: int  # applied, each exactly once
    samples: int


@dataclass(frozen=True)
class TokenRecord:
    """A bearer token, stored by the SHA-256 of its secret text only."""

    id: str  # public, shown in lists and logs
    digest: str  # hex SHA-256 of the whole token
    role: str  # "admin" | "gateway" | "viewer"
    drives: tuple[str, ...]  # a gateway's drives; () for the other roles
    label: str
    created_at: float  # epoch s
    revoked_at: float | None  # epoch s; None while valid


class Store(Protocol):
    def close(self) -> None: ...
    def create_drive(self, record: DriveRecord) -> bool:
        """False if the id exists."""
        ...

    def get_drive(self, drive_id: str) -> DriveRecord | None: ...
    def list_drives(self) -> list[DriveRecord]: ...
    def update_drive(self, record: DriveRecord, events: list[DataEvent] | None = None) -> bool:
        """Replace the drive's configuration and record ``events`` with it, atomically;
        only where the stored record has ``record.created_at`` (a drive deleted, or
        created anew under the id, since it was read: nothing changes, False)."""
        ...

    def delete_drive(self, drive_id: str) -> bool: ...
    def commit_batch(
        self,
        drive_id: str,
        seq: int,
        rows: list[HistoryRow],
        checkpoint: dict[str, Any],
        alarms: list[AlarmUpdate] | None = None,
        samples: int = 0,
        events: list[DataEvent] | None = None,
    ) -> None:
        """Durably store a batch's history rows, checkpoint, alarm changes and events, and
        count it (with its ``samples``) as applied, atomically."""
        ...

    #: Whether :meth:`write_now` on the event loop beats a hop to the writer thread.
    inline_writes: bool

    def prepare_batch(
        self,
        drive_id: str,
        seq: int,
        rows: list[HistoryRow],
        checkpoint: dict[str, Any],
        alarms: list[AlarmUpdate] | None = None,
        samples: int = 0,
        events: list[DataEvent] | None = None,
        position: StreamPosition | None = None,
        created_at: float | None = None,
    ) -> Callable[[Any], None]:
        """:meth:`commit_batch`'s write, encoded, for :meth:`submit` or :meth:`write_now`;
        with ``position``, the partition's position moves to it in the same transaction
        (:class:`Fenced` if the epoch is no longer the partition's); with ``created_at``
        (the drive record's), nothing else is written if the drive is no longer that
        record (deleted, or created anew under its id)."""
        ...

    def position_write(self, position: StreamPosition, drive_id: str | None = None,
                       events: list[DataEvent] | None = None) -> Callable[[Any], None]:  # fmt: skip
        """A write that moves a partition's position past a batch not applied (refused, or
        a duplicate), with the drive's ``events`` saying why."""
        ...

    def claim_partition(self, p: int, owner: str, epoch: int, stream_id: str = "") -> int:
        """Take partition ``p`` for ``owner`` with ``epoch`` (newer than any before, or
        :class:`Fenced`); the stream sequence number applied up to, 0 for none. With the
        ``stream_id`` of another stream than the one recorded (the stream and the lease
        bucket made anew), the partition starts afresh: position and epoch 0."""
        ...

    def submit(self, write: Callable[[Any], T]) -> Future[T]:
        """Queue a write for the writer thread; the future completes once it is durable."""
        ...

    def submit_group(self, writes: Sequence[tuple[Callable[[Any], Any], Future[Any]]]) -> None:
        """Queue writes, each with its future, for the writer thread to commit together."""
        ...

    def write_now(self, writes: Sequence[tuple[Callable[[Any], Any], WriteFuture]],
                  block: bool = True) -> bool:  # fmt: skip
        """Commit writes, each with its future, on the calling thread in one transaction;
        without ``block``, False at once (nothing written) while another writer is at it."""
        ...

    def ingest_stats(self, drive_id: str) -> IngestStats | None: ...
    def purge(self, history_before: float, rollup_before: float) -> tuple[int, int]:
        """Delete history rows before ``history_before`` and rollup blocks that end before
        ``rollup_before`` (epoch s); the counts deleted."""
        ...

    def events(self, drive_id: str, start: float, end: float) -> list[DataEvent]: ...
    def events_of_kinds(self, drive_id: str, kinds: tuple[str, ...]) -> list[DataEvent]:
        """The drive's events of ``kinds``, in the order they were recorded (their stamps
        mix the samples' clock and the server's)."""
        ...

    def record_events(self, drive_id: str, created_at: float, events: list[DataEvent]) -> bool:
        """Record ``events`` of the drive whose record has ``created_at`` (epoch s); False,
        recording nothing, if there is no such record (deleted, or created anew since)."""
        ...

    def alarms(
        self, active: bool | None = None, drive_id: str | None = None
    ) -> list[AlarmRecord]: ...

    def ack_alarm(self, alarm_id: int, by: str, at: float) -> AlarmRecord | None: ...

    def checkpoint(self, drive_id: str) -> tuple[int, dict[str, Any]] | None:
        """(last applied seq, estimator snapshot) of a drive."""
        ...

    def save_snapshot(self, drive_id: str, seq: int, snapshot: dict[str, Any]) -> bool:
        """Replace the snapshot of the drive's checkpoint where it is still at ``seq`` (a
        change of the runtime between batches, such as an arm by declare-cold); False if
        there is none, or a batch after ``seq`` is committed already."""
        ...

    def history(self, drive_id: str, start: float, end: float) -> list[HistoryRow]: ...
    def duty(self, drive_id: str, start: float, end: float) -> tuple[Any, Any, Any]:
        """The history rows' ``t`` (epoch s), ``current_rms_a`` (A) and ``speed_rad_s``
        (rad/s) between ``start`` and ``end``, in time order, as float64 arrays (what a
        duty forecast reads, without a row object each)."""
        ...

    def create_token(self, record: TokenRecord) -> None: ...
    def token_by_digest(self, digest: str) -> TokenRecord | None: ...
    def list_tokens(self) -> list[TokenRecord]: ...
    def revoke_token(self, token_id: str, at: float) -> bool:
        """False if no valid token has that id."""
        ...

    # Webhooks and their outbox (store/webhooks.py, which documents them).
    def create_webhook(self, h: WebhookRecord) -> None: ...
    def update_webhook(self, h: WebhookRecord) -> bool: ...
    def delete_webhook(self, webhook_id: str, at: float) -> bool: ...
    def webhook(self, webhook_id: str) -> WebhookRecord | None: ...
    def webhooks(self) -> list[WebhookRecord]: ...
    def queue_delivery(self, webhook_id: str, key: str, event: str,
                       payload: dict[str, Any], at: float) -> bool: ...  # fmt: skip
    def claim_deliveries(self, now: float | None, lease_s: float, limit: int,
                         expire_s: float = ...) -> list[Delivery]: ...  # fmt: skip
    def settle_delivery(self, d: Delivery, attempt: Attempt, delivered: bool,
                        next_at: float | None) -> None: ...  # fmt: skip
    def delivery_log(self, webhook_id: str, limit: int = 100) -> list[DeliveryRecord]: ...
    def purge_deliveries(self, before: float) -> int: ...

    def history_buckets(
        self, drive_id: str, start: float, end: float, max_points: int
    ) -> dict[str, list[Any]]:
        """Columns ``t``, ``n``, ``<field>_mean|_min|_max``, ``observable_fraction``,
        ``temperature_sd_k``: the RMS of the rows' standard deviations, i.e. the square root
        of their mean variance, K (None for a bucket of rows stored without one), and
        ``implausible_fraction``: the mean of the rows' flagged fractions (None likewise)."""
        ...
