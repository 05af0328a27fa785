"""A batch of one drive's samples as the ingest path carries it: float64 arrays.

Every transport (HTTP, WebSocket, MQTT) parses its bytes here, once, into a
:class:`Batch`; nothing after that converts the samples again. The API schema
of a batch is :class:`~dcmonitor.service.schemas.SampleBatch`, which also
words every refusal of a malformed one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pydantic import TypeAdapter

from dcmonitor.service.schemas import DriveBatch, SampleBatch

FloatArray = NDArray[np.float64]
_ONE = TypeAdapter(SampleBatch)
_MANY = TypeAdapter(list[DriveBatch])


@dataclass(frozen=True, slots=True)
class Batch:
    """Samples ``k`` at ``t0 + k*dt`` (epoch s): interval means of the armature voltage
    ``va`` (V) and current ``ia`` (A) over the intervals ending there; ``seq`` numbers the
    drive's batches."""

    seq: int
    t0: float
    dt: float
    va: FloatArray
    ia: FloatArray
    drive_id: str | None = None

    @classmethod
    def of(cls, b: SampleBatch) -> Batch:
        drive_id = b.drive_id if isinstance(b, DriveBatch) else None
        return cls(b.seq, b.t0, b.dt, np.array(b.va, dtype=np.float64),
                   np.array(b.ia, dtype=np.float64), drive_id)  # fmt: skip

    @property
    def size(self) -> int:
        """Number of samples."""
        return int(self.va.size)

    @property
    def t_end(self) -> float:
        """Time stamp of the last sample, epoch s."""
        return self.t0 + self.dt * (self.va.size - 1)

    def times(self) -> FloatArray:
        """Every sample's time stamp, epoch s."""
        return self.t0 + self.dt * np.arange(self.va.size, dtype=np.float64)


def parse_one(body: bytes | bytearray | str) -> Batch:
    """One drive's batch from JSON; pydantic's ``ValidationError`` names a bad field."""
    return Batch.of(_ONE.validate_json(body))


def parse_many(body: bytes | bytearray | str) -> list[Batch]:
    """Batches of several drives (each with its ``drive_id``) from a JSON array."""
    return [Batch.of(b) for b in _MANY.validate_json(body)]
