"""A tiny plant family through the accuracy study: deterministic; the closed loop earns its place.

Two held-out members, shortened to 25 min (errors count after 20 min), with
the study's own commissioning run and every method. The full family is
``make accuracy``; this checks the machinery and the direction of its claims.
"""

import math

import pytest

from benchmarks import family_study as fs
from dcmonitor.simulation import family

MEMBERS = [family.member(2, "hot-start"), family.member(3, "low-speed-high-current")]


@pytest.fixture(scope="module")
def results() -> list[fs.MemberResult]:
    return [fs.evaluate(m, 1000.0, duration_s=1500.0) for m in MEMBERS]


def test_the_study_repeats_exactly(results: list[fs.MemberResult]) -> None:
    again = fs.evaluate(MEMBERS[0], 1000.0, duration_s=1500.0)
    assert again == results[0]


def test_every_method_reports(results: list[fs.MemberResult]) -> None:
    for r in results:
        assert set(r.temp_rms_k) == {*fs.FILTERS, fs.I2T}
        assert set(r.speed_rms_pct) == {*fs.FILTERS, fs.EMF}
        assert all(math.isfinite(v) for v in r.temp_rms_k.values())
        assert abs(r.calibration_error_pct) < 1.5  # the commissioning run finds Ra0


def test_calibrated_filter_beats_open_loop(results: list[fs.MemberResult]) -> None:
    for r in results:
        t = r.temp_rms_k
        assert t[fs.PRODUCT] < 3.5  # 0.4 and 3.0 K measured
        assert t[fs.PRODUCT] < t[fs.I2T]  # 31.8 and 4.4 K: a hot start, little fan cooling
        assert t[fs.PRODUCT] < t[fs.PREVIOUS]  # 5.6 and 14.1 K
        assert r.two_sd_k[fs.PRODUCT] < 5.0


def test_calibration_is_what_removes_the_resistance_error(
    results: list[fs.MemberResult],
) -> None:
    hot = results[0]  # this plant's Ra0 is 7.6 % below the nominal: 19 K
    assert hot.temp_rms_k[fs.UNCALIBRATED] > 15.0
    assert hot.temp_rms_k[fs.PRODUCT] < 0.1 * hot.temp_rms_k[fs.UNCALIBRATED]
    assert hot.coverage[fs.PRODUCT] >= 0.9 and hot.coverage[fs.UNCALIBRATED] < 0.5


def test_table_has_a_row_per_duty_and_the_uncertainty(results: list[fs.MemberResult]) -> None:
    text = fs.table(results)
    assert "| hot-start | 1 |" in text and "| low-speed-high-current | 1 |" in text
    assert "truth within +-2 sd" in text
    assert "Cold-start calibration of Ra0" in text
