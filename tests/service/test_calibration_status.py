"""The calibration status is read from a drive's events alone: each state and its reason."""

from __future__ import annotations

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.service.calibration_status import status
from dcmonitor.service.store import DataEvent

MOTOR = MotorParameters()


def _e(t: float, kind: str, **detail: object) -> DataEvent:
    return DataEvent(t, kind, dict(detail))


def test_without_evidence_a_drive_is_not_calibrated_and_says_why() -> None:
    st = status(False, MOTOR, [_e(1.0, "time_gap", gap_s=3.0)])
    assert st.state == "not_calibrated" and st.t is None
    assert st.reason.startswith("not calibrated — motor may have been warm: no admin's word")
    assert "standstill of 5.8 h" in st.reason  # 5 H/k0 of the paper's motor


CALIBRATED = MOTOR.model_copy(update={"Ra0": 3.43 * 1.06})


def test_the_admins_word_arms_it_and_the_window_decides() -> None:
    assert status(True, MOTOR, []).state == "armed"
    declared = [_e(5.0, "cold_declared")]
    assert status(False, MOTOR, declared).state == "armed"
    refused = [*declared, _e(400.0, "calibration_refused", factor=1.2,
                             message="Ra0: the cold start …")]  # fmt: skip
    st = status(False, MOTOR, refused)
    assert st.state == "not_calibrated" and st.t == 400.0 and st.factor is None
    assert st.reason == "not calibrated — Ra0: the cold start …"
    applied = [*refused, _e(900.0, "cold_declared"),
               _e(1300.0, "calibration", reason="declared cold", factor=1.06,
                  ra0_ohm=CALIBRATED.Ra0, ra0_relative_sd=0.006,
                  message="Ra0 x 1.0600 (+-0.6%)")]  # fmt: skip
    st = status(False, CALIBRATED, applied)
    assert (st.state, st.t, st.factor, st.ra0_relative_sd) == ("calibrated", 1300.0, 1.06, 0.006)
    assert st.reason == "calibrated (declared cold): Ra0 x 1.0600 (+-0.6%)"
    # A later attempt refused (a gap, a warm motor) leaves the calibration in use, and says so.
    again = [*applied, _e(2000.0, "cold_declared")]
    st = status(False, CALIBRATED, again)
    assert st.state == "armed" and st.factor == 1.06 and "in use: calibrated" in st.reason
    again.append(_e(2400.0, "calibration_refused", message="a gap of 3.0 s …"))
    st = status(False, CALIBRATED, again)
    assert st.state == "calibrated" and st.t == 1300.0 and st.factor == 1.06
    assert st.reason.endswith("; the last attempt was refused: a gap of 3.0 s …")


def test_a_ra0_configured_since_is_not_the_calibrated_one() -> None:
    applied = [_e(400.0, "calibration", reason="new drive", factor=1.06, ra0_ohm=CALIBRATED.Ra0,
                  ra0_relative_sd=0.006, message="Ra0 x 1.0600")]  # fmt: skip
    assert status(True, CALIBRATED, applied).state == "calibrated"
    st = status(True, MOTOR, applied)  # a PATCH put the nameplate's back
    assert st.state == "not_calibrated" and st.factor is None
    assert (
        st.reason == "not calibrated: Ra0 3.43 ohm as configured, set since the last cold "
        "calibration"
    )
    plate = MOTOR.model_copy(update={"Ra0": 3.5})
    commissioned = [*applied, _e(500.0, "commissioned", changes={"Ra0": [CALIBRATED.Ra0, 3.5]})]
    st = status(True, plate, commissioned)
    assert st.state == "not_calibrated" and st.t == 500.0
    assert st.reason.startswith("not calibrated: Ra0 3.5 ohm from the commissioning")
    # A commissioning that left Ra0 alone says nothing about the calibration.
    other = [*applied, _e(500.0, "commissioned", changes={"H": [18000.0, 17000.0]})]
    assert status(True, CALIBRATED, other).state == "calibrated"


def test_a_standstill_arms_it_and_other_events_change_nothing() -> None:
    events = [_e(10.0, "calibration_armed", reason="standstill of 6.1 h"),
              _e(11.0, "data_implausible", reason="x")]  # fmt: skip
    st = status(False, MOTOR, events)
    assert st.state == "armed" and st.t == 10.0
    assert st.reason.startswith("standstill of 6.1 h: the next 300 s")
