"""Storage behind one small interface (``Store``); SQLite is the embedded default."""

from dcmonitor.service.store.base import (
    AlarmRecord,
    AlarmUpdate,
    DriveRecord,
    HistoryRow,
    Store,
    StoreError,
    TokenRecord,
)
from dcmonitor.service.store.sqlite import SqliteStore

__all__ = [
    "AlarmRecord",
    "AlarmUpdate",
    "DriveRecord",
    "HistoryRow",
    "SqliteStore",
    "Store",
    "StoreError",
    "TokenRecord",
]
