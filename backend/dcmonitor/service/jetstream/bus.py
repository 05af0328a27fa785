"""The JetStream objects scale-out runs on, and where a drive's batches go.

- Stream ``DCM_BATCHES``: subjects ``dcm.batches.<partition>``, file storage, a batch a
  message (binary, :func:`dcmonitor.service.batch.encode_binary`) with the drive in the
  ``dcm-drive`` header and its record's creation time in ``dcm-drive-created``,
  deduplicated by ``Nats-Msg-Id`` = ``<drive>/<seq>@<created>`` over
  ``DUPLICATE_WINDOW_S`` (a gateway's retry within it is never stored twice; after it,
  the worker knows the drive's seq).
- Key-value bucket ``dcm_leases``: ``p<k>`` holds the worker that owns partition ``k``
  and ``w-<id>`` each live worker; an entry not renewed within ``lease_s`` expires.
- Subjects ``dcm.live.<drive>``: each applied batch's estimate, for every API node;
  ``dcm.drives.changed``: a drive's configuration changed (:data:`CHANGED`);
  ``dcm.cmd.<partition>``: requests about a drive (declare cold, waveform) to the worker
  that owns its partition.
"""

from __future__ import annotations

import zlib
from typing import Any

import nats
from nats.js import JetStreamContext
from nats.js.api import KeyValueConfig, StorageType, StreamConfig
from nats.js.errors import BadRequestError, NotFoundError
from nats.js.kv import KeyValue

from dcmonitor.service.settings import Settings

STREAM = "DCM_BATCHES"
SUBJECTS = "dcm.batches"
LEASES = "dcm_leases"
LIVE = "dcm.live"
#: Commands about a drive (``cmd.<partition>``), answered by the partition's owner.
COMMANDS = "dcm.cmd"
#: How long an API node waits for the owner's answer, s.
COMMAND_TIMEOUT_S = 5.0
#: A drive created, reconfigured or deleted on some node: its id. API nodes follow the
#: store's record; workers go on under the new configuration (a drive deleted or
#: created anew: its runtime dropped, adopted afresh with its next batch).
CHANGED = "dcm.drives.changed"
DRIVE_HEADER = "dcm-drive"
#: The creation time (epoch s, ``repr`` of the float) of the drive record a batch was
#: published for: a drive deleted and created anew under its id is another drive, and the
#: worker applies none of the former one's batches to it.
CREATED_HEADER = "dcm-drive-created"
#: How long the stream remembers a message id to drop a republished batch, s.
DUPLICATE_WINDOW_S = 120.0


def partition_of(drive_id: str, partitions: int) -> int:
    """The partition a drive's batches go to (stable across processes and versions).

    >>> partition_of("mill-1", 16), partition_of("mill-1", 16) == partition_of("mill-1", 16)
    (1, True)
    """
    return zlib.crc32(drive_id.encode()) % partitions


def subject(partition: int) -> str:
    return f"{SUBJECTS}.{partition}"


def message_id(drive_id: str, seq: int, created_at: float | None = None) -> str:
    """``<drive>/<seq>``, and ``@<created_at>`` of its record: a drive created anew under
    the id within the duplicate window starts its seq again, and is not the same drive.

    >>> message_id("mill-1", 7), message_id("mill-1", 7, 1700000000.25)
    ('mill-1/7', 'mill-1/7@1700000000.25')
    """
    return f"{drive_id}/{seq}" if created_at is None else f"{drive_id}/{seq}@{created_at!r}"


def created_at(headers: dict[str, str] | None) -> float | None:
    """The drive record's creation time a message names (None: published without it)."""
    raw = (headers or {}).get(CREATED_HEADER)
    try:
        return None if raw is None else float(raw)
    except ValueError:
        return None


async def connect(url: str, name: str) -> tuple[Any, JetStreamContext]:
    """A NATS connection (reconnecting for ever) and its JetStream context."""
    nc = await nats.connect(url, name=name, max_reconnect_attempts=-1, reconnect_time_wait=0.5)
    return nc, nc.jetstream()


async def ensure_stream(js: JetStreamContext, settings: Settings) -> None:
    """Create the batch stream, or bring its limits to the settings'. ``ValueError`` naming the
    setting if the stream was made for another number of partitions: nodes and workers
    that disagree on it would send a drive's batches to two workers."""
    partitions, replicas = settings.partitions, settings.stream_replicas
    max_age_s = settings.stream_max_age_days * 86400.0
    description = f"dcmonitor batches, partitions={partitions}"
    try:
        info = await js.stream_info(STREAM)
    except NotFoundError:
        info = None
    if info is not None and info.config.description not in (None, description):
        raise ValueError(f"partitions: {partitions}, but the stream {STREAM} was made for "
                         f"'{info.config.description}' (set DCMONITOR_PARTITIONS alike "
                         "everywhere)")  # fmt: skip
    config = StreamConfig(name=STREAM, subjects=[f"{SUBJECTS}.*"], storage=StorageType.FILE,
                          num_replicas=replicas, max_age=max_age_s, description=description,
                          duplicate_window=DUPLICATE_WINDOW_S)  # fmt: skip
    try:
        await js.add_stream(config)
    except BadRequestError:  # exists with other limits
        await js.update_stream(config)


async def stream_identity(js: JetStreamContext) -> str:
    """The batch stream and the lease bucket as made: their creation times. Made anew (a
    NATS server that lost its files), they number messages and lease revisions from 1
    again, and what PostgreSQL recorded of the old ones must not be taken for theirs."""
    batches = await js.stream_info(STREAM)
    leases = await js.stream_info(f"KV_{LEASES}")  # a bucket is a stream of that name
    return f"{_created(batches)}/{_created(leases)}"


def _created(info: Any) -> str:
    return "" if info.created is None else info.created.isoformat()


async def leases(js: JetStreamContext, lease_s: float) -> KeyValue:
    """The lease bucket (created on first use)."""
    try:
        return await js.key_value(LEASES)
    except Exception:  # noqa: BLE001 (not there yet)
        return await js.create_key_value(KeyValueConfig(bucket=LEASES, history=1, ttl=lease_s,
                                                        storage=StorageType.FILE))  # fmt: skip
