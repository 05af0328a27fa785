"""A tiny plant family through the accuracy study: deterministic; the closed loop earns its place.

Two held-out members, shortened to 25 min (errors count after 20 min), each
calibrated on its own first 300 s as the service does, and every method. The full family is
``make accuracy``; this checks the machinery and the direction of its claims.
"""

import math

import pytest

from benchmarks import family_study as fs
from dcmonitor.simulation import family

MEMBERS = [family.member(4, "heating"), family.member(2, "hot-start")]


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


def test_a_cold_first_run_calibration_beats_nominal_and_open_loop(
    results: list[fs.MemberResult],
) -> None:
    r = results[0]  # heating from cold, declared so: the first 300 s calibrate Ra0
    t = r.temp_rms_k
    assert abs(r.calibration_error_pct) < 1.0
    assert t[fs.DECLARED] < 2.0
    assert t[fs.DECLARED] < 0.5 * t[fs.PRODUCT]  # the default: nominal Ra0, not calibrated
    assert t[fs.DECLARED] < t[fs.I2T]
    assert r.coverage[fs.DECLARED] >= 0.9 and r.two_sd_k[fs.DECLARED] < 5.0
    # Not calibrated, the default's sd carries the datasheet's 5 % and covers its error.
    assert r.coverage[fs.PRODUCT] >= 0.9 and r.two_sd_k[fs.PRODUCT] > 20.0


def test_a_warm_first_run_misleads_a_calibration_declared_cold(
    results: list[fs.MemberResult],
) -> None:
    # The hazard the README states: a winding 40 K warm reads 16 % more resistance; on this
    # plant (Ra0 7.6 % below the nominal) that lands within 3 sd of the datasheet's 5 % and
    # is applied when an admin wrongly declares the motor cold. The default does not.
    hot = results[1]
    assert hot.calibration_error_pct > 10.0
    assert hot.temp_rms_k[fs.DECLARED] > hot.temp_rms_k[fs.PRODUCT] > 15.0


def test_table_has_a_row_per_duty_and_the_uncertainty(results: list[fs.MemberResult]) -> None:
    text = fs.table(results)
    assert "| hot-start | 1 |" in text and "| heating | 1 |" in text
    assert "truth within +-2 sd" in text
    assert "Cold-start calibration of Ra0" in text


def test_a_drive_registered_warm_is_not_misread_by_default() -> None:
    """25 K warm at install: a first run declared cold reads the warmth as 10 % of Ra0 and
    the winding about 25 K cold from then on; the default, not calibrated, does not."""
    r = fs.evaluate(family.warm_install(3, 25.0), 1000.0, duration_s=1500.0)  # Ra0 nominal
    assert r.duty == "warm-install-25K"
    assert r.temp_rms_k[fs.DECLARED] > 15.0
    assert r.temp_rms_k[fs.PRODUCT] < 0.5 * r.temp_rms_k[fs.DECLARED]
    assert "| 25K | 1 |" in fs.warm_table([r])
