"""A JSON batch straight into float64 arrays, for the bodies gateways send every second.

pydantic reads a batch's thousands of numbers into Python floats, which are then
copied into arrays: on the ingest path that cost more than filtering them. The plain
object gateways write (the five keys once each, unescaped, in any order) is read in
one compiled pass (:func:`scan_one`), the header's numbers checked against JSON's
grammar and converted by Python; any other shape msgspec reads (keys, escapes, unknown,
repeated or missing fields, the header's types), leaving ``va`` and ``ia`` as raw bytes
for the same compiled scanner, with JSON's number grammar. The one pass saves
msgspec's walk over the arrays' bytes: a 19 kB body in 45-50 us against 75-82 us
(measured side by side, 2026-12-21).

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
_SEQ_DIGITS = len(str(_SEQ_END))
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


@njit(cache=True, inline="always")
def _skip_space(buf: NDArray[np.uint8], i: int, n: int) -> int:
    while i < n and _is_space(buf[i]):
        i += 1
    return i


@njit(cache=True, inline="always")
def _array(buf: NDArray[np.uint8], i: int, out: FloatArray, k: int,
           pow10: FloatArray) -> tuple[int, int, float, bool]:  # fmt: skip
    """The JSON array of numbers at ``buf[i]`` (its ``[``) into ``out`` from index ``k``:
    the index after its ``]``, the new ``k``, the largest magnitude and True; False if it
    is not one, is empty, or has a number not on the exact path."""
    n = buf.size
    top = 0.0
    if i >= n or buf[i] != 91:  # [
        return i, k, top, False
    i += 1
    while True:
        i = _skip_space(buf, i, n)
        neg = False
        if i < n and buf[i] == 45:  # -
            neg = True
            i += 1
        if i >= n:
            return i, k, top, False
        m = 0
        digits = 0  # significant digits in m
        e10 = 0
        c = buf[i]
        if c == 48:  # a leading 0 stands alone
            i += 1
            if i < n and 48 <= buf[i] <= 57:
                return i, k, top, False
        elif 49 <= c <= 57:
            while i < n and 48 <= buf[i] <= 57:
                if digits >= 15:
                    return i, k, top, False
                m = m * 10 + (buf[i] - 48)
                digits += 1
                i += 1
        else:
            return i, k, top, False  # not a number (an empty array too: the schema words it)
        integer = True
        if i < n and buf[i] == 46:  # .
            integer = False
            i += 1
            if not (i < n and 48 <= buf[i] <= 57):
                return i, k, top, False
            while i < n and 48 <= buf[i] <= 57:
                d = buf[i] - 48
                if m == 0 and d == 0:
                    e10 -= 1  # a leading zero of the fraction
                else:
                    if digits >= 15:
                        return i, k, top, False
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
                return i, k, top, False
            ex = 0
            while i < n and 48 <= buf[i] <= 57:
                if ex < 100_000:
                    ex = ex * 10 + (buf[i] - 48)
                elif m != 0:
                    # Far off the exact path; capped, it would not read true.
                    return i, k, top, False
                i += 1
            e10 += sign * ex
        if m == 0:
            if integer:
                neg = False  # "-0" is the integer 0 to the schema, so 0.0; "-0.0" is -0.0
            v = 0.0
        elif m > _MAX_MANTISSA or e10 > 22 or e10 < -22:
            return i, k, top, False
        elif e10 >= 0:
            v = float(m) * pow10[e10]
        else:
            v = float(m) / pow10[-e10]
        if v > top:
            top = v
        out[k] = -v if neg else v
        k += 1
        i = _skip_space(buf, i, n)
        if i < n and buf[i] == 44:  # ,
            i += 1
            continue
        if i < n and buf[i] == 93:  # ]
            return i + 1, k, top, True
        return i, k, top, False


# error_model="numpy": no zero check before each division (by an exact power of ten, never
# zero), which cost the scan a fifth of its time; the same doubles.
@njit(cache=True, error_model="numpy")
def scan_numbers(buf: NDArray[np.uint8], pow10: FloatArray) -> tuple[FloatArray, float, bool]:
    """The JSON array of numbers in ``buf`` (whitespace around it allowed), its largest
    magnitude and True; an empty array and False if it is not one, or has a number not on
    the exact path."""
    n = buf.size
    out = np.empty(n // 2 + 1)
    i, k, top, ok = _array(buf, _skip_space(buf, 0, n), out, 0, pow10)
    if not ok or _skip_space(buf, i, n) != n:
        return out[:0].copy(), 0.0, False
    return out[:k].copy(), top, True


@njit(cache=True, inline="always")
def _key(buf: NDArray[np.uint8], a: int, b: int) -> int:
    """Which of the one-drive keys ``buf[a:b]`` is: 0 seq, 1 t0, 2 dt, 3 va, 4 ia; else -1."""
    if b - a == 3:
        return 0 if buf[a] == 115 and buf[a + 1] == 101 and buf[a + 2] == 113 else -1
    if b - a != 2:
        return -1
    c, d = buf[a], buf[a + 1]
    if c == 116 and d == 48:  # t0
        return 1
    if c == 100 and d == 116:  # dt
        return 2
    if d == 97:  # va, ia
        return 3 if c == 118 else 4 if c == 105 else -1
    return -1


@njit(cache=True, inline="always")
def _number_end(buf: NDArray[np.uint8], i: int, integer: bool) -> int:
    """The end of the JSON number at ``buf[i]`` (an integer only, with ``integer``: a
    fraction or exponent is the schema's to judge); -1 if there is none."""
    n = buf.size
    if i < n and buf[i] == 45:  # -
        i += 1
    if i >= n or not 48 <= buf[i] <= 57:
        return -1
    if buf[i] == 48:
        i += 1
    else:
        while i < n and 48 <= buf[i] <= 57:
            i += 1
    if i < n and (buf[i] == 46 or buf[i] == 101 or buf[i] == 69):  # . e E
        if integer:
            return -1
        if buf[i] == 46:
            i += 1
            if not (i < n and 48 <= buf[i] <= 57):
                return -1
            while i < n and 48 <= buf[i] <= 57:
                i += 1
        if i < n and (buf[i] == 101 or buf[i] == 69):
            i += 1
            if i < n and (buf[i] == 43 or buf[i] == 45):
                i += 1
            if not (i < n and 48 <= buf[i] <= 57):
                return -1
            while i < n and 48 <= buf[i] <= 57:
                i += 1
    return i


@njit(cache=True, error_model="numpy")
def scan_one(buf: NDArray[np.uint8], pow10: FloatArray
             ) -> tuple[NDArray[np.int64], FloatArray, FloatArray, float, bool]:  # fmt: skip
    """A one-drive body in one pass, where it is the plain object gateways write: the
    five keys once each, in any order, unescaped, and nothing else. Returns where the
    ``seq``, ``t0`` and ``dt`` numbers lie (start and end of each, JSON's grammar checked,
    for Python to convert exactly), ``va`` and ``ia`` (read as :func:`scan_numbers`
    does), their largest magnitude and True; False for anything else (then msgspec reads
    the body)."""
    n = buf.size
    spans = np.zeros(6, np.int64)
    out = np.empty(n // 2 + 1)
    none = (spans, out[:0], out[:0], 0.0, False)  # views: nothing copied on the way in
    i = _skip_space(buf, 0, n)
    if i >= n or buf[i] != 123:  # {
        return none
    i += 1
    seen, k, top = 0, 0, 0.0
    va0 = va1 = ia0 = ia1 = 0
    while True:
        i = _skip_space(buf, i, n)
        if i >= n or buf[i] != 34:  # "
            return none
        i += 1
        a = i
        while i < n and buf[i] != 34:
            if buf[i] == 92 or buf[i] < 32 or buf[i] >= 128:  # an escape, a control, UTF-8
                return none
            i += 1
        if i >= n:
            return none
        key = _key(buf, a, i)
        if key < 0 or seen & (1 << key):  # unknown or repeated: msgspec and the schema judge
            return none
        seen |= 1 << key
        i = _skip_space(buf, i + 1, n)
        if i >= n or buf[i] != 58:  # :
            return none
        i = _skip_space(buf, i + 1, n)
        if key <= 2:
            j = _number_end(buf, i, key == 0)
            if j < 0:
                return none
            spans[2 * key] = i
            spans[2 * key + 1] = j
            i = j
        else:
            first = k
            i, k, big, ok = _array(buf, i, out, k, pow10)
            if not ok:
                return none
            top = max(top, big)
            if key == 3:
                va0, va1 = first, k
            else:
                ia0, ia1 = first, k
        i = _skip_space(buf, i, n)
        if i < n and buf[i] == 44:  # ,
            i += 1
            continue
        if i < n and buf[i] == 125:  # }
            break
        return none
    if seen != 31 or _skip_space(buf, i + 1, n) != n:
        return none
    return spans, out[va0:va1].copy(), out[ia0:ia1].copy(), top, True


def _numbers(raw: msgspec.Raw) -> FloatArray | None:
    values, top, ok = scan_numbers(np.frombuffer(raw, dtype=np.uint8), _POW10)
    if not ok or top > _ABS_MAX:  # ok: not empty (an empty array fails the scan)
        return None
    return values


def _in_bounds(seq: int, t0: float, dt: float) -> bool:
    return 0 <= seq < _SEQ_END and 0.0 < t0 < _T0_END and _DT_MIN < dt <= _DT_MAX


def _arrays(h: _Head) -> tuple[FloatArray, FloatArray] | None:
    """``va`` and ``ia`` (V, A) of a header within the schema's bounds; else None."""
    if not _in_bounds(h.seq, h.t0, h.dt):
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
    let the schema judge the body (whatever the reason: it words every refusal).

    The plain object gateways write is read in one compiled pass (:func:`scan_one`);
    any other shape by msgspec, its arrays by the same scanner."""
    raw = body.encode() if isinstance(body, str) else body
    spans, va, ia, top, plain = scan_one(np.frombuffer(raw, dtype=np.uint8), _POW10)
    if plain:
        if spans[1] - spans[0] > _SEQ_DIGITS:
            return None  # beyond any seq (and int() refuses thousands of digits)
        # JSON's grammar is checked: int() and float() read each number exactly, as the
        # schema does (a float correctly rounded, whatever its digits).
        seq = int(raw[spans[0] : spans[1]])
        t0, dt = float(raw[spans[2] : spans[3]]), float(raw[spans[4] : spans[5]])
        if not _in_bounds(seq, t0, dt) or top > _ABS_MAX or va.size != ia.size:
            return None
        return seq, t0, dt, va, ia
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
