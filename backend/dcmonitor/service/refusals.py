"""Why a batch is refused, the same for every transport (HTTP, WebSocket, MQTT)."""

from __future__ import annotations

from dcmonitor.estimation.estimator import InvalidSamplesError
from dcmonitor.service.store import StoreError


def refusal(e: BaseException) -> tuple[int, str, str] | None:
    """(HTTP status, message, metrics reason) of a refused batch, for every transport;
    None for an exception that is not a refusal."""
    if isinstance(e, InvalidSamplesError):
        return 422, str(e), "invalid"
    if isinstance(e, TimeWentBack):
        return 409, str(e), "time_went_back"
    if isinstance(e, DriveNotFound):
        return 404, str(e), "unknown_drive"
    if isinstance(e, StoreError):
        return 503, f"storage unavailable: {e}", "storage"
    return None


class DriveNotFound(LookupError):
    def __init__(self, drive_id: str) -> None:
        super().__init__(f"drive '{drive_id}' not found")
        self.drive_id = drive_id


class DriveExists(ValueError):
    def __init__(self, drive_id: str) -> None:
        super().__init__(f"drive '{drive_id}' already exists")


class TimeWentBack(ValueError):
    """A batch that starts at or before the drive's last processed sample (409)."""
