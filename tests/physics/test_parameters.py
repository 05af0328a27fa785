import pytest
from pydantic import ValidationError

from dcmonitor.physics.parameters import MotorParameters


def test_defaults_are_the_papers_motor() -> None:
    p = MotorParameters()
    assert (p.Ra0, p.La, p.ke, p.kt, p.alpha) == (3.43, 0.034, 0.9348, 0.9348, 0.004)
    assert (p.k0, p.kT, p.k_ir, p.H, p.J, p.b) == (4.33, 0.0028, 0.0041, 18000.0, 0.387, 0.0842)
    assert p.J / p.b == pytest.approx(4.6, rel=1e-3)  # the paper's mechanical time constant


def test_json_round_trip_keeps_every_field() -> None:
    p = MotorParameters(Ra0=2.0, H=12000.0)
    assert MotorParameters.from_json(p.to_json()) == p


def test_missing_fields_take_defaults() -> None:
    assert MotorParameters.from_json('{"La": 0.05}') == MotorParameters(La=0.05)


def test_invalid_resistance_names_the_field() -> None:
    with pytest.raises(ValidationError) as err:
        MotorParameters(Ra0=-1.0)
    assert err.value.errors()[0]["loc"] == ("Ra0",)
    assert "Ra0" in str(err.value)
    assert "greater than 0" in str(err.value)


def test_unknown_field_is_refused() -> None:
    with pytest.raises(ValidationError) as err:
        MotorParameters.from_json('{"Ra": 3.0}')
    assert err.value.errors()[0]["loc"] == ("Ra",)


def test_restating_for_another_ambient_keeps_the_absolute_resistance() -> None:
    p = MotorParameters()
    hot = p.at_ambient(40.0)
    # Winding at 90 degC: rise 70 K above 20 degC ambient, or 50 K above 40 degC.
    assert hot.resistance_ohm(50.0) == pytest.approx(p.resistance_ohm(70.0), rel=1e-12)
    assert hot.Ra0 == pytest.approx(3.43 * 1.08, rel=1e-12)
