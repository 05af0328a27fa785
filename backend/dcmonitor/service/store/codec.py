"""How a checkpoint is written: MessagePack (its numpy arrays as float64 bytes) in base64.

A checkpoint is committed with every batch, so its encoding is on the ingest path.
Every float is exact, NaN and infinities included, and the encoding costs a tenth of
Python's ``json`` (measured: 8 us against 80 us for a drive's 2.6 kB checkpoint;
the JSON encoders that are fast write NaN as null). The text is ``MAGIC`` and the
base64 of the MessagePack; an array is the extension ``_F64``: its number of
dimensions (u8), each dimension (u32), then its values, all little-endian.

Checkpoints written before, JSON with arrays as ``{"__f64__": base64, "shape": [...]}``
(or lists, older still), read as they were; a snapshot MessagePack cannot hold (an
integer beyond 64 bits) is still written in that JSON.
"""

from __future__ import annotations

import base64
import json
import struct
from typing import Any

import msgspec
import numpy as np

#: Starts every encoded checkpoint (a JSON one starts with "{").
MAGIC = "mp1:"
_F64 = 1  # the MessagePack extension type of a float64 array
_TAG = "__f64__"


def _plain(value: Any, array: Any) -> Any:
    """``value`` as the encoders take it: a float array through ``array`` (given it as
    little-endian float64, C order), a numpy scalar as its Python value."""
    if isinstance(value, np.ndarray):
        return array(np.asarray(value, dtype="<f8", order="C"))
    if isinstance(value, np.floating | np.integer | np.bool_):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not serialisable in a checkpoint")


def _ext(arr: np.ndarray) -> msgspec.msgpack.Ext:
    head = struct.pack(f"<B{arr.ndim}I", arr.ndim, *arr.shape)
    return msgspec.msgpack.Ext(_F64, head + arr.tobytes())


def _tagged(arr: np.ndarray) -> dict[str, Any]:
    return {_TAG: base64.b64encode(arr.tobytes()).decode("ascii"), "shape": list(arr.shape)}


def _enc_hook(value: Any) -> Any:
    return _plain(value, _ext)


def _json_default(value: Any) -> Any:
    return _plain(value, _tagged)


def _ext_hook(code: int, data: memoryview) -> Any:
    if code != _F64:
        raise ValueError(f"checkpoint: unknown extension type {code}")
    ndim = data[0]
    shape = struct.unpack_from(f"<{ndim}I", data, 1)
    flat = np.frombuffer(data, dtype="<f8", offset=1 + 4 * ndim)
    return flat.reshape(shape).astype(np.float64)


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)
_DECODER = msgspec.msgpack.Decoder(ext_hook=_ext_hook)


def _json_hook(obj: dict[str, Any]) -> Any:
    if _TAG in obj:
        flat = np.frombuffer(base64.b64decode(obj[_TAG]), dtype="<f8")
        return flat.reshape(obj["shape"]).astype(np.float64)
    return obj


def encode(snapshot: dict[str, Any]) -> str:
    """``snapshot`` (str-keyed dicts, lists, numbers, strings, None and float arrays) as
    ASCII text."""
    try:
        packed = _ENCODER.encode(snapshot)
    except OverflowError:  # an integer beyond 64 bits: JSON holds it
        return json.dumps(snapshot, default=_json_default, separators=(",", ":"))
    return MAGIC + base64.b64encode(packed).decode("ascii")


def decode(text: str | bytes) -> dict[str, Any]:
    """An :func:`encode`'d snapshot (or a JSON one of an older version), its arrays as
    numpy float64 arrays."""
    if isinstance(text, bytes | bytearray):
        text = bytes(text).decode()
    if text.startswith(MAGIC):
        out: dict[str, Any] = _DECODER.decode(base64.b64decode(text[len(MAGIC) :]))
        return out
    out = json.loads(text, object_hook=_json_hook)
    return out
