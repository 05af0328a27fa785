"""Storage behind one small interface (``Store``): SQLite (the embedded default) or
PostgreSQL, chosen by the database URL."""

from pathlib import Path

from dcmonitor.service.store.base import (
    AlarmRecord,
    AlarmUpdate,
    DataEvent,
    DriveRecord,
    Fenced,
    HistoryRow,
    IngestStats,
    Store,
    StoreError,
    StreamPosition,
    TokenRecord,
)
from dcmonitor.service.store.sql import ROLLUP_MIN_BUCKET_S, ROLLUP_S
from dcmonitor.service.store.sqlite import SqliteStore
from dcmonitor.service.store.webhooks import Attempt, Delivery, DeliveryRecord, WebhookRecord

__all__ = [
    "ROLLUP_MIN_BUCKET_S",
    "ROLLUP_S",
    "AlarmRecord",
    "Attempt",
    "Delivery",
    "DeliveryRecord",
    "AlarmUpdate",
    "DataEvent",
    "DriveRecord",
    "Fenced",
    "HistoryRow",
    "IngestStats",
    "SqliteStore",
    "Store",
    "StoreError",
    "StreamPosition",
    "TokenRecord",
    "WebhookRecord",
    "open_store",
]


def open_store(url: str) -> Store:
    """The store a database URL names: ``sqlite:///PATH`` or ``postgresql://...``."""
    from dcmonitor.service.settings import POSTGRES_PREFIXES, SQLITE_PREFIX

    if url.startswith(SQLITE_PREFIX):
        return SqliteStore(Path(url[len(SQLITE_PREFIX) :]))
    if url.startswith(POSTGRES_PREFIXES):
        from dcmonitor.service.store.postgres import PostgresStore

        return PostgresStore(url)
    raise ValueError(f"database_url: not sqlite:/// or postgresql:// ({url})")
