"""Whether a gateway's sample clock is locked to the converter's ripple (pure numpy).

A gateway whose ADC clock is locked to the mains (20 samples a 50 Hz period at 1 kHz, as a
PLL-synchronised front end or a simulator gives) puts the ripple's harmonics above half the
sample rate onto the ripple itself, always at the same phase: the 9th and 11th of a 100 Hz
ripple fold onto the 100 Hz the filter reads the resistance from, and read it a few per
cent off for as long as the lock holds (measured: 1.3-2.4 % with a choke, 7 % without). A
free-running crystal, tens of ppm off, or the mains' own wander, turns that phase, and the
error averages out within minutes.

So the test is whether the ripple's waveform keeps its phase on the sample grid. Once a
``check_s`` (10 s), a batch's voltage is folded at its ripple period ``P`` (the whole
number of samples, 4-50, after which the waveform repeats; none: no test), over at most
``WINDOW`` samples, by absolute
sample number ``round(t / h) mod P``; the fundamental's phase of that template is compared
with the template's of ``compare_s`` (60 s) before. A shift below ``LOCK_SHIFT_SAMPLES``
is one vote for *locked*; the last ``VOTES`` comparisons decide by majority (a load step
moves the firing angle, and with it the phase, once). A crystal 5 ppm off shifts the
pattern by 0.3 samples a minute, the mains' wander by far more.

Units: s, V; shifts and periods in samples.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Periods tried, samples.
MIN_PERIOD = 4
MAX_PERIOD = 50
#: A waveform repeats at ``P`` when the mean square of ``va[k] - va[k - P]`` is below this
#: share of twice the variance of ``va`` (a ripple far above the noise).
REPEAT_SHARE = 0.05
#: A shift below this over ``compare_s``, samples, is a vote for locked.
LOCK_SHIFT_SAMPLES = 0.02
VOTES = 5
#: Least samples in a batch for a test, and the most one test looks at.
MIN_SAMPLES = 200
WINDOW = 1000


def ripple_period(va: FloatArray) -> int | None:
    """The whole number of samples (4-50) after which ``va`` repeats best, if it does.

    >>> k = np.arange(1000)
    >>> ripple_period(300.0 * np.abs(np.sin(2 * np.pi * k / 20)))  # a 50 Hz bridge at 1 kHz
    10
    """
    v = va - va.mean()
    var = float(np.mean(v * v))
    if va.size < MIN_SAMPLES or var <= 0.0:
        return None
    periods = range(MIN_PERIOD, min(MAX_PERIOD, va.size // 4) + 1)
    errs = [float(np.mean((v[p:] - v[:-p]) ** 2)) for p in periods]
    best = min(errs)
    if best >= REPEAT_SHARE * 2.0 * var:
        return None
    # Every multiple of the period repeats as well, within the noise: the shortest.
    return next(p for p, e in zip(periods, errs, strict=True) if e <= 1.5 * best + 1e-9 * var)


def _phase(t: FloatArray, va: FloatArray, h: float, p: int) -> float:
    """The fundamental's phase (rad) of ``va`` folded at ``p`` by absolute sample number."""
    idx = np.rint(t / h).astype(np.int64) % p
    template = np.bincount(idx, weights=va, minlength=p) / np.maximum(
        np.bincount(idx, minlength=p), 1
    )
    return float(np.angle(np.fft.rfft(template - template.mean())[1]))


class SamplingLock:
    """Watches batches of one drive and says whether its sample clock is locked to the
    ripple: ``locked`` is None until enough comparisons, then True or False."""

    def __init__(self, check_s: float = 10.0, compare_s: float = 60.0) -> None:
        self.check_s = check_s
        self.compare_s = compare_s
        self._next_s = -math.inf
        self._refs: deque[tuple[float, int, float, float]] = deque()  # t, P, h, phase
        self._votes: deque[bool] = deque(maxlen=VOTES)

    @property
    def locked(self) -> bool | None:
        if len(self._votes) < VOTES:
            return None
        return sum(self._votes) * 2 > len(self._votes)

    def update(self, t: FloatArray, va: FloatArray) -> None:
        """Look at a batch (times s, increasing; voltages V): a window of ``WINDOW`` samples
        for every check due in it (a long recording has many)."""
        n = t.size
        while n >= MIN_SAMPLES and t[-1] >= self._next_s:
            lo = min(int(np.searchsorted(t, self._next_s)), max(n - WINDOW, 0))
            hi = min(lo + WINDOW, n)
            if hi - lo < MIN_SAMPLES:
                return
            self._check(t[lo:hi], va[lo:hi])
            self._next_s = float(t[hi - 1]) + self.check_s

    def _check(self, t: FloatArray, va: FloatArray) -> None:
        steps = np.diff(t)
        h = float(np.median(steps))
        if not (h > 0.0 and np.all(np.abs(steps - h) < 0.01 * h)):
            return  # uneven sampling: no template
        p = ripple_period(va)
        if p is None:
            self._votes.clear()  # no steady ripple to be locked to
            self._refs.clear()
            return
        now = float(t[-1])
        phase = _phase(t, va, h, p)
        while self._refs and now - self._refs[0][0] > 2.0 * self.compare_s:
            self._refs.popleft()
        ref = next((r for r in self._refs if now - r[0] >= self.compare_s), None)
        if ref is not None and ref[1] == p and ref[2] == h:
            turn = (phase - ref[3] + math.pi) % (2.0 * math.pi) - math.pi
            self._votes.append(abs(turn) * p / (2.0 * math.pi) < LOCK_SHIFT_SAMPLES)
            self._refs = deque(r for r in self._refs if r[0] > ref[0])
        self._refs.append((now, p, h, phase))
