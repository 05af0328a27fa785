"""The storage interface: drive configurations, history, checkpoints."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol


class StoreError(RuntimeError):
    """The store could not do what was asked (not a client error)."""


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


class Store(Protocol):
    def close(self) -> None: ...
    def create_drive(self, record: DriveRecord) -> bool:
        """False if the id exists."""
        ...

    def get_drive(self, drive_id: str) -> DriveRecord | None: ...
    def list_drives(self) -> list[DriveRecord]: ...
    def update_drive(self, record: DriveRecord) -> None: ...
    def delete_drive(self, drive_id: str) -> bool: ...
    def commit_batch(
        self, drive_id: str, seq: int, rows: list[HistoryRow], checkpoint: dict[str, Any]
    ) -> None:
        """Durably store a processed batch's history rows and the new checkpoint, atomically."""
        ...

    def checkpoint(self, drive_id: str) -> tuple[int, dict[str, Any]] | None:
        """(last applied seq, estimator snapshot) of a drive."""
        ...

    def history(self, drive_id: str, start: float, end: float) -> list[HistoryRow]: ...
