"""The last minutes of a drive's raw samples, for commissioning from its own data.

"The last 10 min were a no-load run-up": to fit a test from a span of
ingested samples the service must still hold them, and the history keeps
only 1 s rows. Each drive keeps its committed batches (float32: a
gateway's ADC has far fewer bits) for ``span_s`` behind the newest sample;
about 4.8 MB per drive for 10 min at 1 kHz. It lives in memory: a restart
empties it (the durable record is the history), so a span is fitted while
it is fresh. Times are epoch s.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


class SpanError(ValueError):
    """A span the buffer cannot give; ``field`` is ``start`` or ``end`` or ``span``."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


class RawBuffer:
    """Committed batches of one drive, the last ``span_s`` of them (0: keep none)."""

    def __init__(self, span_s: float) -> None:
        self.span_s = span_s
        self._parts: deque[tuple[float, float, NDArray[np.float32], NDArray[np.float32]]] = deque()

    def append(self, t0: float, dt: float, va: ArrayLike, ia: ArrayLike) -> None:
        """A committed batch: samples ``t0 + k dt`` (retries of it are never appended)."""
        if self.span_s <= 0.0:
            return
        self._parts.append(
            (t0, dt, np.asarray(va, dtype=np.float32), np.asarray(ia, dtype=np.float32))
        )
        newest = t0 + dt * (self._parts[-1][2].size - 1)
        while self._parts and self._end(self._parts[0]) < newest - self.span_s:
            self._parts.popleft()

    @staticmethod
    def _end(part: tuple[float, float, NDArray[np.float32], NDArray[np.float32]]) -> float:
        return part[0] + part[1] * (part[2].size - 1)

    def extent(self) -> tuple[float, float] | None:
        """(first, last) sample time held, epoch s; None when empty."""
        if not self._parts:
            return None
        return self._parts[0][0], self._end(self._parts[-1])

    def window(self, start: float, end: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Samples with ``start <= t <= end`` as float64 (t, va, ia); the span must be held
        whole and without gaps (a gap would read as a step of the test)."""
        self.check_held(start, end)
        t, va, ia = self.samples(start, end)
        check_span(t, start, end)
        return t, va, ia

    def check_held(self, start: float, end: float) -> None:
        """:class:`SpanError` unless ``[start, end]`` (epoch s) is within what is held."""
        if not end > start:
            raise SpanError("end", f"end ({end}) must be after start ({start})")
        held = self.extent()
        if held is None:
            raise SpanError(
                "span",
                "the drive keeps no raw samples (none received since the "
                "service started, or raw_buffer_s is 0)",
            )
        if start < held[0] or end > held[1] + 1e-9:
            raise SpanError(
                "start" if start < held[0] else "end",
                f"the drive holds raw samples from {held[0]:.3f} to {held[1]:.3f} (epoch s) only",
            )

    def samples(self, start: float, end: float, skip: int = 0,
                limit: int | None = None) -> tuple[FloatArray, FloatArray, FloatArray]:  # fmt: skip
        """The held samples with ``start <= t <= end`` (t, va, ia as float64), unchecked:
        from the ``skip``-th of them, at most ``limit`` (a span sent in parts)."""
        ts, vs, cs = [], [], []
        room = limit if limit is not None else -1
        for t0, dt, va, ia in self._parts:
            if room == 0:
                break
            if t0 + dt * (va.size - 1) < start or t0 > end:
                continue
            tt = t0 + dt * np.arange(va.size)
            keep = np.flatnonzero((tt >= start) & (tt <= end))
            if skip >= keep.size:
                skip -= keep.size
                continue
            keep = keep[skip:] if room < 0 else keep[skip : skip + room]
            skip = 0
            if room > 0:
                room -= keep.size
            ts.append(tt[keep])
            vs.append(va[keep].astype(np.float64))
            cs.append(ia[keep].astype(np.float64))
        if not ts:
            return np.zeros(0), np.zeros(0), np.zeros(0)
        return (np.asarray(np.concatenate(ts), dtype=np.float64),
                np.asarray(np.concatenate(vs), np.float64),
                np.asarray(np.concatenate(cs), np.float64))  # fmt: skip


def check_span(t: FloatArray, start: float, end: float) -> None:
    """:class:`SpanError` if the samples at ``t`` (s) are fewer than two or have a gap."""
    if t.size < 2:
        raise SpanError("span", f"fewer than two samples between {start} and {end} "
                        "(epoch s)")  # fmt: skip
    if t.size > 2:
        step = np.diff(t)
        dt = float(np.median(step))
        gap = np.flatnonzero(step > 1.5 * dt)
        if gap.size:
            k = int(gap[0])
            raise SpanError(
                "span",
                f"a gap of {step[k]:.3f} s in the samples at "
                f"{t[k]:.3f} (epoch s): choose a span without one",
            )
