"""A fast, strict reader of gateway sample CSV files (used by ``dcmonitor replay``).

Format: a header line naming the columns (``t``, ``va``, ``ia`` required,
``ambient_c`` optional, any order, spaces around names and a UTF-8 BOM
allowed), then one row of decimal numbers per sample. Units: ``t`` in s,
``va`` in V, ``ia`` in A, ``ambient_c`` in degC. ``\\n`` or ``\\r\\n`` line ends,
a missing final newline and blank lines are accepted.

A row is bad when a field is not a number, when it has the wrong number of
fields, when a value is not finite (``nan``, ``inf``, overflow), or when its
``t`` is out of order. Bad rows are left out of the arrays but always counted
(``Samples.n_bad``) and the first ``max_reported`` in file order are described
(``Samples.bad_rows``, sorted by line); the caller decides whether to refuse
the file. A bad header or an unreadable file raises :class:`SamplesCsvError`.

Time order is checked against the last two accepted rows, ``t_last`` and the
one before it, ``t_prev`` (``-inf`` while only one row is accepted). A row
with ``t > t_last`` is accepted. A row with ``t_prev < t < t_last`` shows that
the last accepted row was a forward outlier (one corrupted stamp such as
``0.100, 0.101, 1000.0, 0.103``): that row is retracted from the arrays and
reported as ``t out of order with its neighbours (its t s)``, and the new row
is accepted. Because ``t_prev`` is ``-inf`` for the first accepted row, a first
row larger than the second is retracted the same way. Any other row
(``t <= t_prev``: a genuine step back; or ``t == t_last``: a repeated stamp) is
bad with ``t not greater than previous t (t_last s)``, as before. Each
retraction removes one row, so a descending run of stamps is retracted row by
row, but two *increasing* consecutive outliers (``1000.0, 1001.0, 0.103``)
are not recognised: the rows after them are all out of order, as they were
before this rule.

Numbers are parsed in numba (``_parse_rows``): up to 19 significant digits go
into an int64 mantissa ``m`` with a decimal exponent ``e``. When
``m < 2**53`` and ``|e| <= 22`` both ``m`` and ``10**e`` are exact doubles, so
``m * 10**e`` (or ``m / 10**-e``) is one correctly rounded operation and equals
Python's ``float()``; this covers fixed-point gateway values such as
``1234.567``. Otherwise (16+ digits as ``repr()`` writes, or ``|e| > 22``) the
fallback ``float(m) * 10.0**e`` rounds two or three times: up to 1 ulp off for
``|e| <= 22``, up to 2 ulp beyond (subnormal results may be worse).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

CHUNK_BYTES = 8 << 20  # parse in ~8 MB pieces (extended to the next line end)
TEXT_CHARS = 80  # BadRow.text is truncated to this many characters

COLUMNS = ("t", "va", "ia", "ambient_c")  # row index in the kernel's output
REQUIRED = ("t", "va", "ia")

# Bad-row codes written by the kernel.
OK, NOT_A_NUMBER, NOT_FINITE, FIELD_COUNT, T_ORDER, T_RETRACTED = range(6)

_NL, _CR, _SP, _TAB, _COMMA, _DOT, _PLUS, _MINUS = 10, 13, 32, 9, 44, 46, 43, 45
_MANT_LIMIT = 922337203685477580  # (2**63 - 1) // 10: one more digit still fits in int64
_POW10 = np.array([float(10**k) for k in range(23)])  # 1e0 .. 1e22, all exact doubles
_BOM = b"\xef\xbb\xbf"


@dataclass(frozen=True)
class BadRow:
    """One rejected row: 1-based file line, column name ("" for a wrong field count)."""

    line: int
    column: str
    text: str
    reason: str


class SamplesCsvError(ValueError):
    """The file cannot be read, or its header is not a valid sample header."""


@dataclass(frozen=True)
class Samples:
    """Good rows as (n_good,) float64 arrays (s, V, A, degC); the first bad rows; all counted."""

    t: FloatArray
    va: FloatArray
    ia: FloatArray
    ambient_c: FloatArray | None
    bad_rows: list[BadRow]
    n_bad: int


@njit(cache=True)
def _to_float(m, e):  # type: ignore[no-untyped-def]
    """``m * 10**e`` for an int64 ``m >= 0``: correctly rounded if m < 2**53 and |e| <= 22."""
    if m == 0:
        return 0.0
    if -22 <= e <= 22:
        # Exact 10**e; with m < 2**53 one rounding, otherwise float(m) rounds first (<= 1 ulp).
        return float(m) * _POW10[e] if e >= 0 else float(m) / _POW10[-e]
    if e > 308:  # m >= 1, so at least 1e309
        return math.inf
    if e < -300:  # keep the power of ten a normal number
        return float(m) * math.pow(10.0, float(e + 300)) * 1e-300
    return float(m) * math.pow(10.0, float(e))


@njit(cache=True)
def _skip_field(buf, i, n):  # type: ignore[no-untyped-def]
    """Index of the next ',' or '\\n' (or ``n``) at or after ``i``."""
    while i < n and buf[i] != _COMMA and buf[i] != _NL:
        i += 1
    return i


@njit(cache=True)
def _is_space(c):  # type: ignore[no-untyped-def]
    return c == _SP or c == _TAB or c == _CR


def _word_code(word: str) -> int:
    """Lower-case letters packed base 32, as ``_special`` packs a field's letters."""
    code = 0
    for letter in word:
        code = code * 32 + ord(letter) - 96
    return code


_NON_FINITE_WORDS = np.array([_word_code(w) for w in ("nan", "inf", "infinity")])


@njit(cache=True)
def _special(buf, i, n):  # type: ignore[no-untyped-def]
    """Status of a field at ``i`` (past any sign) that has no digits: nan/inf or not a number."""
    j = i
    while j < n and (65 <= buf[j] <= 90 or 97 <= buf[j] <= 122):
        j += 1
    code = 0  # at most 9 letters: enough to tell "infinity" from longer words
    for k in range(i, min(j, i + 9)):
        code = code * 32 + (int(buf[k]) | 32) - 96
    while j < n and _is_space(buf[j]):
        j += 1
    if (j >= n or buf[j] == _COMMA or buf[j] == _NL) and np.any(_NON_FINITE_WORDS == code):
        return NOT_FINITE, j
    return NOT_A_NUMBER, _skip_field(buf, j, n)


@njit(cache=True)
def _parse_field(buf, i, n):  # type: ignore[no-untyped-def]
    """Parse the field starting at ``i``: (value, status, index of its ',' / '\\n' / ``n``)."""
    while i < n and _is_space(buf[i]):
        i += 1
    neg = False
    if i < n and (buf[i] == _PLUS or buf[i] == _MINUS):
        neg = buf[i] == _MINUS
        i += 1
    m = 0  # the first (up to 19) significant digits
    e = 0  # decimal exponent of m's last digit
    digits = 0
    dot = False
    while i < n:
        c = buf[i]
        if 48 <= c <= 57:
            if m < _MANT_LIMIT:
                m = m * 10 + (int(c) - 48)
                e -= 1 if dot else 0
            elif not dot:
                e += 1  # an integer digit beyond the mantissa
            digits += 1
        elif c == _DOT and not dot:
            dot = True
        else:
            break
        i += 1
    if digits == 0:
        status, i = _special(buf, i, n) if not dot else (NOT_A_NUMBER, _skip_field(buf, i, n))
        return math.nan, status, i
    if i < n and (buf[i] | 32) == 101:  # 'e' or 'E'
        i += 1
        exp_neg = False
        if i < n and (buf[i] == _PLUS or buf[i] == _MINUS):
            exp_neg = buf[i] == _MINUS
            i += 1
        x = 0
        exp_start = i
        while i < n and 48 <= buf[i] <= 57:
            x = min(x * 10 + (int(buf[i]) - 48), 100000)  # far beyond any float's range
            i += 1
        if i == exp_start:
            return math.nan, NOT_A_NUMBER, _skip_field(buf, i, n)
        e += -x if exp_neg else x
    while i < n and _is_space(buf[i]):
        i += 1
    if i < n and buf[i] != _COMMA and buf[i] != _NL:
        return math.nan, NOT_A_NUMBER, _skip_field(buf, i, n)
    v = _to_float(m, e)
    if neg:
        v = -v
    return v, OK if math.isfinite(v) else NOT_FINITE, i


@njit(cache=True)
def _record_bad(bad, bad_t, n_bad, line, field, code, start, end, n_got, t, late):  # type: ignore[no-untyped-def]
    """Describe bad row number ``n_bad`` (0-based) in ``bad`` / ``bad_t`` if it is among the first.

    Rows found in file order (``late`` False) are only kept while there is
    room. A retracted row is found after later rows, so when ``bad`` is full
    it replaces the described row with the largest line if that line is
    larger: ``bad`` always holds the bad rows with the smallest lines.
    """
    k = n_bad
    if n_bad >= bad.shape[0]:
        if not late or bad.shape[0] == 0:
            return
        k = np.argmax(bad[:, 0])
        if bad[k, 0] < line:
            return
    bad[k] = (line, field, code, start, end, n_got)
    bad_t[k] = t


@njit(cache=True)
def _parse_rows(buf, pos, stop, field_cols, t_field, out, state, bad, bad_t):  # type: ignore[no-untyped-def]
    """Parse every line that starts in ``buf[pos:stop]``; return the index after the last one.

    ``field_cols[k]`` is the output row of field ``k``; good rows go to
    ``out[:, n_good]``. ``state = [line, n_good, n_bad, last_line, last_start,
    last_end]`` carries across calls (the last three locate the last accepted
    row, which a later row may retract). Bad rows are described in ``bad``
    (line, field (-1: wrong count), code, start and end offset, fields) and
    ``bad_t`` (the t the reason quotes), see :func:`_record_bad`.
    """
    n = buf.size
    n_fields = field_cols.size
    line, n_good, n_bad = state[0], state[1], state[2]
    last_line, last_start, last_end = state[3], state[4], state[5]
    t_last = out[0, n_good - 1] if n_good > 0 else -math.inf
    t_prev = out[0, n_good - 2] if n_good > 1 else -math.inf
    row = np.empty(out.shape[0])
    while pos < stop:
        line += 1
        start = pos
        i = pos
        while i < n and _is_space(buf[i]):
            i += 1
        if i >= n or buf[i] == _NL:  # blank line
            pos = i + 1
            continue
        field = 0
        err_field = -1
        err_code = OK
        while True:
            v, status, i = _parse_field(buf, i, n)
            if field < n_fields:
                row[field_cols[field]] = v
                if status != OK and err_field < 0:
                    err_field = field
                    err_code = status
            field += 1
            if i < n and buf[i] == _COMMA:
                i += 1
            else:
                break
        pos = i + 1
        code = OK
        if field != n_fields:
            code = FIELD_COUNT
            err_field = -1
        elif err_field >= 0:
            code = err_code
        elif row[0] <= t_last:
            if t_prev < row[0] < t_last:  # the last accepted row is the outlier: retract it
                n_good -= 1
                args = (last_line, t_field, T_RETRACTED, last_start, last_end, n_fields)
                _record_bad(bad, bad_t, n_bad, *args, t_last, True)
                n_bad += 1
                t_last = t_prev  # the row is accepted below, leaving t_prev unchanged
            else:
                code = T_ORDER
                err_field = t_field
        if code == OK:
            out[:, n_good] = row
            n_good += 1
            t_prev, t_last = t_last, row[0]
            last_line, last_start, last_end = line, start, i
            continue
        _record_bad(bad, bad_t, n_bad, line, err_field, code, start, i, field, t_last, False)
        n_bad += 1
    state[0], state[1], state[2] = line, n_good, n_bad
    state[3], state[4], state[5] = last_line, last_start, last_end
    return min(pos, n)


@njit(cache=True)
def _scan_lines(buf):  # type: ignore[no-untyped-def]
    """(index of the first '\\n' or ``buf.size``, number of '\\n' in ``buf``)."""
    first = 0
    while first < buf.size and buf[first] != _NL:
        first += 1
    count = 0
    for i in range(buf.size):
        count += buf[i] == _NL
    return first, count


def _parse_header(raw: bytes) -> list[str]:
    if raw.startswith(_BOM):
        raw = raw[len(_BOM) :]
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise SamplesCsvError("header: not valid UTF-8") from None
    if not text.strip():
        raise SamplesCsvError("header: first line is blank")
    names = [name.strip() for name in text.split(",")]
    for kind, which in (
        ("unknown", [name for name in names if name not in COLUMNS]),
        ("duplicate", sorted({name for name in names if names.count(name) > 1}, key=names.index)),
        ("missing", [name for name in REQUIRED if name not in names]),
    ):
        if which:
            plural = "s" if len(which) > 1 else ""
            raise SamplesCsvError(f"header: {kind} column{plural} " + ", ".join(map(repr, which)))
    return names


def _bad_row(buf: NDArray[np.uint8], names: list[str], info: list[int], t: float) -> BadRow:
    line, field, code, start, end, n_got = info
    text = bytes(buf[start:end]).decode("utf-8", errors="replace").rstrip("\r")
    if code == FIELD_COUNT:
        reason = f"expected {len(names)} fields, got {n_got}"
    elif code == NOT_A_NUMBER:
        reason = "not a number"
    elif code == NOT_FINITE:
        reason = "not finite"
    elif code == T_ORDER:
        reason = f"t not greater than previous t ({t!r} s)"
    else:
        reason = f"t out of order with its neighbours ({t!r} s)"
    return BadRow(line, names[field] if field >= 0 else "", text[:TEXT_CHARS], reason)


def read_samples_csv(
    path: str | os.PathLike[str],
    *,
    progress: Callable[[int, int], None] | None = None,
    max_reported: int = 100,
) -> Samples:
    """Read a gateway sample CSV file into float64 arrays.

    Parameters
    ----------
    path : str or path-like
        The CSV file (header ``t,va,ia`` or ``t,va,ia,ambient_c``, any order).
    progress : callable, optional
        Called as ``progress(bytes_done, bytes_total)`` after each ~8 MB chunk;
        the last call is ``(bytes_total, bytes_total)``.
    max_reported : int
        At most this many bad rows are described in ``bad_rows`` (all are counted).

    Returns
    -------
    Samples
        ``t`` (s), ``va`` (V), ``ia`` (A), ``ambient_c`` (degC, or None when the
        column is absent), each of shape (n_good,); ``bad_rows`` and ``n_bad``.

    Raises
    ------
    SamplesCsvError
        The file cannot be read or its header is invalid.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "run.csv"
    >>> _ = path.write_text("t,va,ia\\n0.001,100.0,7.5\\n0.002,x,7.6\\n0.003,101.0,7.4\\n")
    >>> samples = read_samples_csv(path)
    >>> samples.t.size, samples.n_bad, samples.bad_rows[0].line, samples.bad_rows[0].reason
    (2, 1, 3, 'not a number')
    """
    if max_reported < 0:
        raise ValueError("max_reported: must be >= 0")
    try:
        buf = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise SamplesCsvError(f"cannot read {os.fspath(path)!r}: {exc.strerror or exc}") from None
    size = int(buf.size)
    if size == 0:
        raise SamplesCsvError("header: file is empty")
    header_end, n_newlines = (int(x) for x in _scan_lines(buf))
    names = _parse_header(bytes(buf[:header_end]))
    field_cols = np.array([COLUMNS.index(name) for name in names], dtype=np.int64)
    has_ambient = "ambient_c" in names
    data_start = min(header_end + 1, size)
    # Every row ends with a newline except perhaps the last: an upper bound.
    out = np.empty((4 if has_ambient else 3, n_newlines + 1))
    # [line, n_good, n_bad, last accepted row's line, start, end]; line 1 is the header
    state = np.array([1, 0, 0, 0, 0, 0], dtype=np.int64)
    n_slots = min(max_reported, n_newlines + 1)
    bad = np.zeros((n_slots, 6), dtype=np.int64)
    bad_t = np.zeros(n_slots)
    t_field = names.index("t")
    pos = data_start
    while True:
        stop = min(pos + CHUNK_BYTES, size)
        pos = int(_parse_rows(buf, pos, stop, field_cols, t_field, out, state, bad, bad_t))
        if progress is not None:
            progress(pos, size)
        if pos >= size:
            break
    n_good, n_bad = int(state[1]), int(state[2])
    # Retracted rows are found after later bad rows: put the described ones in file order.
    order = np.argsort(bad[:n_bad, 0], kind="stable")
    rows = [
        _bad_row(buf, names, info, t)
        for info, t in zip(bad[order].tolist(), bad_t[order].tolist(), strict=True)
    ]
    return Samples(
        t=out[0, :n_good],
        va=out[1, :n_good],
        ia=out[2, :n_good],
        ambient_c=out[3, :n_good] if has_ambient else None,
        bad_rows=rows,
        n_bad=n_bad,
    )
