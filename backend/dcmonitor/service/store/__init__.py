"""Storage behind one small interface (``Store``); SQLite is the embedded default."""

from dcmonitor.service.store.base import (
    AlarmRecord,
    AlarmUpdate,
    DataEvent,
    DriveRecord,
    HistoryRow,
    IngestStats,
    Store,
    StoreError,
    TokenRecord,
)
from dcmonitor.service.store.sqlite import SqliteStore

__all__ = [
    "AlarmRecord",
    "AlarmUpdate",
    "DataEvent",
    "DriveRecord",
    "HistoryRow",
    "IngestStats",
    "SqliteStore",
    "Store",
    "StoreError",
    "TokenRecord",
]
