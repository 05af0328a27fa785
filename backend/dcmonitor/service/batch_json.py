"""A JSON batch straight into float64 arrays, for the bodies gateways send every second.

pydantic reads a batch's thousands of numbers into Python floats, which are then
copied into arrays: on the ingest path that cost more than filtering them. Here
msgspec reads the object (keys, escapes, unknown or missing fields, the header's
types) and leaves ``va`` and ``ia`` as raw bytes; a compiled scanner reads each into
an array in one pass, with JSON's number grammar.

A number is taken only where it can be read exactly: at most 15 significant digits
(an integrating ADC's 16 bits need 5) and a decimal exponent within +-22, where
``m * 10**e`` (or ``m / 10**-e``) of the exact integers is one correctly rounded
IEEE operation (Clinger's fast path), the same double pydantic reads. Anything else
(longer numbers, a field out of bounds, malformed JSON, a value pydantic would coerce)
returns None, and the caller parses the body with the API schema, which decides and
words every refusal.
"""

from __future__ import annotations

import re

import msgspec
import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
#: The API schema's bounds (:class:`~dcmonitor.service.schemas.SampleBatch`).
_SEQ_END, _T0_END, _DT_MIN, _DT_MAX, _ABS_MAX = 2**63, 1e11, 1e-6, 1.0, 1e5
_DRIVE_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}")
#: Exact mantissas: at most 2**53 - 1 (15 decimal digits always are).
_MAX_MANTISSA = 2**53 - 1
_POW10 = np.array([10.0**k for k in range(23)])  # exact doubles, 10**0 .. 10**22


class _Head(msgspec.Struct, forbid_unknown_fields=True):
    seq: int
    t0: float
    dt: float
    va: msgspec.Raw
    ia: msgspec.Raw


class _DriveHead(_Head, forbid_unknown_fields=True):
    drive_id: str


_ONE = msgspec.json.Decoder(_Head)
_MANY = msgspec.json.Decoder(list[_DriveHead])


@njit(cache=True)
def _is_space(c: int) -> bool:
    return c == 32 or c == 9 or c == 10 or c == 13


@njit(cache=True)
def scan_numbers(buf: NDArray[np.uint8], pow10: FloatArray) -> tuple[FloatArray, bool]:
    """The JSON array of numbers in ``buf`` (whitespace around it allowed) and True; an
    empty array and False if it is not one, or has a number not on the exact path."""
    n = buf.size
    out = np.empty(n // 2 + 1)
    fail = (out[:0].copy(), False)
    i = 0
    while i < n and _is_space(buf[i]):
        i += 1
    if i >= n or buf[i] != 91:  # [
        return fail
    i += 1
    k = 0
    while True:
        while i < n and _is_space(buf[i]):
            i += 1
        neg = False
        if i < n and buf[i] == 45:  # -
            neg = True
            i += 1
        if i >= n:
            return fail
        m = 0
        digits = 0  # significant digits in m
        e10 = 0
        c = buf[i]
        if c == 48:  # a leading 0 stands alone
            i += 1
            if i < n and 48 <= buf[i] <= 57:
                return fail
        elif 49 <= c <= 57:
            while i < n and 48 <= buf[i] <= 57:
                if digits >= 15:
                    return fail
                m = m * 10 + (buf[i] - 48)
                digits += 1
                i += 1
        else:
            return fail  # not a number (an empty array too: the schema words it)
        integer = True
        if i < n and buf[i] == 46:  # .
            integer = False
            i += 1
            if not (i < n and 48 <= buf[i] <= 57):
                return fail
            while i < n and 48 <= buf[i] <= 57:
                d = buf[i] - 48
                if m == 0 and d == 0:
                    e10 -= 1  # a leading zero of the fraction
                else:
                    if digits >= 15:
                        return fail
                    m = m * 10 + d
                    digits += 1
                    e10 -= 1
                i += 1
        if i < n and (buf[i] == 101 or buf[i] == 69):  # e E
            integer = False
            i += 1
            sign = 1
            if i < n and (buf[i] == 43 or buf[i] == 45):
                if buf[i] == 45:
                    sign = -1
                i += 1
            if not (i < n and 48 <= buf[i] <= 57):
                return fail
            ex = 0
            while i < n and 48 <= buf[i] <= 57:
                if ex < 100_000:
                    ex = ex * 10 + (buf[i] - 48)
                elif m != 0:
                    return fail  # far off the exact path; capped, it would not read true
                i += 1
            e10 += sign * ex
        if m == 0:
            if integer:
                neg = False  # "-0" is the integer 0 to the schema, so 0.0; "-0.0" is -0.0
            v = 0.0
        elif m > _MAX_MANTISSA or e10 > 22 or e10 < -22:
            return fail
        elif e10 >= 0:
            v = float(m) * pow10[e10]
        else:
            v = float(m) / pow10[-e10]
        out[k] = -v if neg else v
        k += 1
        while i < n and _is_space(buf[i]):
            i += 1
        if i < n and buf[i] == 44:  # ,
            i += 1
            continue
        if i < n and buf[i] == 93:  # ]
            i += 1
            break
        return fail
    while i < n and _is_space(buf[i]):
        i += 1
    if i != n:
        return fail
    return out[:k].copy(), True


def _numbers(raw: msgspec.Raw) -> FloatArray | None:
    values, ok = scan_numbers(np.frombuffer(raw, dtype=np.uint8), _POW10)
    if not ok or values.size == 0 or np.abs(values).max() > _ABS_MAX:
        return None
    return values


def _arrays(h: _Head) -> tuple[FloatArray, FloatArray] | None:
    """``va`` and ``ia`` (V, A) of a header within the schema's bounds; else None."""
    if not (0 <= h.seq < _SEQ_END and 0.0 < h.t0 < _T0_END and _DT_MIN < h.dt <= _DT_MAX):
        return None
    va = _numbers(h.va)
    ia = None if va is None else _numbers(h.ia)
    if va is None or ia is None or va.size != ia.size:
        return None
    return va, ia


#: The bytes of a one-drive body outside its two arrays, at most, for the direct read:
#: the header's keys and numbers need about 80. A repeated key's earlier value (below)
#: cannot nest past the schema parser's limit (200) in this much.
HEAD_BUDGET = 256


def _utf8(body: bytes | bytearray | str) -> bool:
    if isinstance(body, str) or body.isascii():
        return True
    try:
        bytes(body).decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


def _plain(body: bytes | bytearray | str, batches: int) -> bool:
    """Whether ``body`` is UTF-8 with no more brackets than ``batches`` batches need.
    msgspec keeps the last of a repeated key, as the schema does, but skips an earlier
    ``va`` or ``ia`` less strictly than the schema's parser (invalid UTF-8 in it, or
    nesting past the parser's limit): such a body goes to the schema."""
    text = body if isinstance(body, str) else bytes(body)
    opens = text.count("[") if isinstance(text, str) else text.count(b"[")
    objects = text.count("{") if isinstance(text, str) else text.count(b"{")
    return _utf8(body) and opens <= 2 * batches + 1 and objects <= batches


def read_one(body: bytes | bytearray | str) -> tuple[int, float, float, FloatArray,
                                                     FloatArray] | None:  # fmt: skip
    """``(seq, t0 s, dt s, va V, ia A)`` of a valid one-drive batch on the exact path; None:
    let the schema judge the body (whatever the reason: it words every refusal)."""
    try:
        h = _ONE.decode(body)
    except Exception:  # noqa: BLE001 (malformed in any way: the schema says how)
        return None
    # As _plain's check, cheaper (counting brackets costs as much as the scan): no room
    # outside the arrays for a value nested too deep.
    if len(body) - len(h.va) - len(h.ia) > HEAD_BUDGET or not _utf8(body):
        return None
    arrays = _arrays(h)
    return None if arrays is None else (h.seq, h.t0, h.dt, *arrays)


def read_many(body: bytes | bytearray | str) -> list[tuple[str, int, float, float, FloatArray,
                                                           FloatArray]] | None:  # fmt: skip
    """As :func:`read_one`, for a JSON array of batches each with its ``drive_id``."""
    try:
        heads = _MANY.decode(body)
    except Exception:  # noqa: BLE001 (malformed in any way: the schema says how)
        return None
    if not _plain(body, len(heads)):
        return None
    out = []
    for h in heads:
        arrays = _arrays(h)
        if arrays is None or _DRIVE_ID.fullmatch(h.drive_id) is None:
            return None
        out.append((h.drive_id, h.seq, h.t0, h.dt, *arrays))
    return out
