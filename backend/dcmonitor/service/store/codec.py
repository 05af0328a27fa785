"""How a checkpoint is written: JSON, with its numpy arrays as base64 of float64.

A checkpoint is committed with every batch, so its encoding is on the ingest path:
the filter's state vectors (a few hundred floats) as text would cost more than the
filter itself, and as binary they are also exact. Other values stay plain JSON
(NaN included, as Python's ``json`` writes it); lists from older versions read as
they were.
"""

from __future__ import annotations

import base64
import json
from typing import Any

import numpy as np

_TAG = "__f64__"


def _default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        arr = np.ascontiguousarray(value, dtype="<f8")
        return {_TAG: base64.b64encode(arr.tobytes()).decode("ascii"), "shape": list(arr.shape)}
    if isinstance(value, np.floating | np.integer | np.bool_):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _hook(obj: dict[str, Any]) -> Any:
    if _TAG in obj:
        flat = np.frombuffer(base64.b64decode(obj[_TAG]), dtype="<f8")
        return flat.reshape(obj["shape"]).astype(np.float64)
    return obj


def encode(snapshot: dict[str, Any]) -> str:
    """``snapshot`` (JSON-able data and float arrays) as text."""
    return json.dumps(snapshot, default=_default, separators=(",", ":"))


def decode(text: str | bytes) -> dict[str, Any]:
    """An :func:`encode`'d snapshot, its arrays as numpy float64 arrays."""
    out: dict[str, Any] = json.loads(text, object_hook=_hook)
    return out
