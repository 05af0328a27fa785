"""A batch of one drive's samples as the ingest path carries it: float64 arrays.

Every transport (HTTP, WebSocket, MQTT) parses its bytes here, once, into a
:class:`Batch`; nothing after that converts the samples again. The API schema
of a batch is :class:`~dcmonitor.service.schemas.SampleBatch`, which also
words every refusal of a malformed one.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import TypeAdapter

from dcmonitor.service.batch_json import read_many, read_one
from dcmonitor.service.schemas import DriveBatch, SampleBatch

FloatArray = NDArray[np.float64]
#: The binary form (stream messages, and the ingest body of ``BINARY_MEDIA_TYPE``):
#: 40 bytes of header, then ``va`` (V) and ``ia`` (A) as n little-endian float64 each.
#: The header, little-endian: magic ``DCMB``, version (u8, 1), 3 bytes of padding, seq
#: (u64), t0 (f64, epoch s), dt (f64, s), n (u32), 4 bytes of padding.
BINARY_MEDIA_TYPE = "application/vnd.dcmonitor.batch"
_MAGIC, _VERSION = b"DCMB", 1
_HEAD = struct.Struct("<4sBxxxQddI4x")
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
    """One drive's batch from JSON; pydantic's ``ValidationError`` names a bad field.

    Read straight into arrays where it can be exactly (:mod:`.batch_json`), else by the
    schema: the same batch either way."""
    got = read_one(body)
    if got is not None:
        return Batch(*got)
    return Batch.of(_ONE.validate_json(body))


def parse_many(body: bytes | bytearray | str) -> list[Batch]:
    """Batches of several drives (each with its ``drive_id``) from a JSON array."""
    got = read_many(body)
    if got is not None:
        return [Batch(seq, t0, dt, va, ia, drive_id) for drive_id, seq, t0, dt, va, ia in got]
    return [Batch.of(b) for b in _MANY.validate_json(body)]


def encode_binary(batch: Batch) -> bytes:
    """``batch`` (already validated) in the binary form :func:`parse_binary` reads."""
    head = _HEAD.pack(_MAGIC, _VERSION, batch.seq, batch.t0, batch.dt, batch.size)
    # Each array copied once, into the result (ascontiguousarray: a view if it is "<f8").
    return b"".join((head, np.ascontiguousarray(batch.va, "<f8").data,
                     np.ascontiguousarray(batch.ia, "<f8").data))  # fmt: skip


def parse_binary(data: bytes, drive_id: str | None = None) -> Batch:
    """A batch :func:`encode_binary` wrote (``ValueError`` for anything else): no parsing of
    numbers, the arrays are views of ``data``'s bytes, copied once."""
    if len(data) < _HEAD.size:
        raise ValueError(f"binary batch: {len(data)} bytes, shorter than its header")
    magic, version, seq, t0, dt, n = _HEAD.unpack_from(data)
    if magic != _MAGIC or version != _VERSION:
        raise ValueError(f"binary batch: not a version {_VERSION} batch")
    if len(data) != _HEAD.size + 16 * n:
        raise ValueError(f"binary batch: {len(data)} bytes for {n} samples")
    arrays = np.frombuffer(data, dtype="<f8", offset=_HEAD.size, count=2 * n)
    return Batch(int(seq), float(t0), float(dt), arrays[:n].astype(np.float64),
                 arrays[n:].astype(np.float64), drive_id)  # fmt: skip


def binary_header(data: bytes) -> tuple[int, float] | None:
    """``(seq, t0 s)`` from a binary batch's header, even of one that does not parse whole."""
    if len(data) < _HEAD.size or data[:4] != _MAGIC:
        return None
    head = _HEAD.unpack_from(data)
    return int(head[2]), float(head[3])


class BinaryBatchError(ValueError):
    """A binary batch body refused: ``errors`` as pydantic words them (loc, msg, type)."""

    def __init__(self, errors: list[dict[str, Any]]) -> None:
        super().__init__("; ".join(f"{e['loc']}: {e['msg']}" for e in errors))
        self.errors = errors


def parse_binary_body(data: bytes) -> Batch:
    """A gateway's binary batch (``BINARY_MEDIA_TYPE``), checked against the same bounds
    as ``SampleBatch`` (:class:`BinaryBatchError` naming the field and index)."""

    def refuse(loc: list[str | int], msg: str, kind: str) -> BinaryBatchError:
        return BinaryBatchError([{"loc": loc, "msg": msg, "type": kind}])

    try:
        batch = parse_binary(data)
    except ValueError as e:
        raise refuse([], str(e), "binary_invalid") from None
    if batch.seq >= 2**63:
        raise refuse(["seq"], "Input should be less than 9223372036854775808", "less_than")
    if not (0.0 < batch.t0 < 1e11):
        raise refuse(["t0"], "t0 must be an epoch time in s, 0 < t0 < 1e11", "finite_number")
    if not (1e-6 < batch.dt <= 1.0):
        raise refuse(["dt"], "dt must be a sample interval in s, 1e-6 < dt <= 1", "less_than_equal")
    if batch.size < 1:
        raise refuse(["va"], "List should have at least 1 item after validation", "too_short")
    for name, arr in (("va", batch.va), ("ia", batch.ia)):
        ok = np.isfinite(arr) & (np.abs(arr) <= 1e5)
        if not ok.all():
            k = int(np.argmin(ok))
            raise refuse([name, k], f"Input should be a finite number within +-1e5 "
                                    f"({float(arr[k])})", "finite_number")  # fmt: skip
    return batch
