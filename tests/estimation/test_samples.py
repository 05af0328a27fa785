"""The compiled batch checks and row boundaries against the numpy they replace."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from dcmonitor.estimation import samples


def numpy_row_starts(t: np.ndarray, every_s: float, last_bucket: float) -> np.ndarray:
    bucket = np.floor(t / every_s + 1e-9)
    prev = np.empty_like(bucket)
    prev[0] = last_bucket
    prev[1:] = bucket[:-1]
    idx = np.flatnonzero(bucket > prev).astype(np.int64)
    if last_bucket == -math.inf and idx.size and idx[0] == 0:
        idx = idx[1:]
    return idx


@pytest.mark.parametrize("every_s", [1.0, 0.1, 0.25, 10.0, 1e-3, 0.3])
@pytest.mark.parametrize("dt", [1e-3, 2.5e-4, 0.0137, 0.5])
def test_row_starts_are_numpys(every_s: float, dt: float) -> None:
    rng = np.random.default_rng(int(every_s * 1e4 + dt * 1e6))
    now = float(int(time.time()))  # stamps like a drive's today, on and off a boundary
    for t0 in (now, now + 0.9995, 0.001, 123.4567):
        t = t0 + dt * np.arange(int(rng.integers(1, 3000)), dtype=np.float64)
        for last in (-math.inf, math.floor(t[0] / every_s + 1e-9) - 1.0,
                     math.floor(t[0] / every_s + 1e-9)):  # fmt: skip
            got = samples.row_starts(t, every_s, last)
            assert got.dtype == np.int64
            assert np.array_equal(got, numpy_row_starts(t, every_s, last)), (t0, last)
    jittered = np.cumsum(rng.uniform(1e-4, 2e-3, 5000)) + time.time()
    assert np.array_equal(samples.row_starts(jittered, every_s, -math.inf),
                          numpy_row_starts(jittered, every_s, -math.inf))  # fmt: skip


def test_the_first_bad_sample_is_found_where_numpy_finds_it() -> None:
    a = np.arange(10.0)
    assert samples.first_non_finite(a) == -1 and samples.first_not_increasing(a) == -1
    assert samples.first_non_finite(np.zeros(0)) == -1
    for bad in (math.nan, math.inf, -math.inf):
        b = a.copy()
        b[[3, 7]] = bad
        assert samples.first_non_finite(b) == int(np.argmin(np.isfinite(b))) == 3
    c = a.copy()
    c[5] = c[4]  # repeated
    c[8] = 2.0  # and back
    assert samples.first_not_increasing(c) == int(np.flatnonzero(np.diff(c) <= 0)[0]) + 1 == 5
    assert samples.first_not_increasing(np.array([1.0])) == -1


def test_the_span_of_flowing_current_is_where_current_flows_says() -> None:
    from dcmonitor.estimation.calibration import current_flow_span, current_flows

    rng = np.random.default_rng(5)
    for n in (1, 2, 99, 100, 101, 1000):
        t = time.time() + 1e-3 * np.arange(n)
        for ia in (np.zeros(n), rng.normal(0.0, 0.3, n), rng.normal(0.0, 3.0, n),
                   np.where(np.arange(n) % 400 < 50, 8.0, 0.0)):  # fmt: skip
            for dt in (1e-3, None):
                on = np.flatnonzero(current_flows(t, ia, 1.0, dt))
                span = current_flow_span(t, ia, 1.0, dt)
                assert span == (None if on.size == 0 else (int(on[0]), int(on[-1])))
    assert current_flow_span(np.zeros(0), np.zeros(0), 1.0) is None
