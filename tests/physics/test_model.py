import numpy as np
import pytest

from dcmonitor.physics.model import jacobian, model_rhs, steady_state
from dcmonitor.physics.parameters import MotorParameters


@pytest.mark.parametrize(
    "x",
    [
        np.array([7.75, 86.0, 51.96]),
        np.array([0.0, 10.0, 5.0]),
        np.array([-3.0, -40.0, 80.0]),
        np.array([7.75, 86.0, 51.96, 2.5]),
    ],
)
def test_jacobian_matches_central_differences(x: np.ndarray) -> None:
    p = MotorParameters()
    a = jacobian(x, p)
    numeric = np.empty_like(a)
    for j in range(x.size):
        d = 1e-6 * max(1.0, abs(x[j]))
        e = np.zeros_like(x)
        e[j] = d
        numeric[:, j] = (model_rhs(x + e, 50.0, p) - model_rhs(x - e, 50.0, p)) / (2 * d)
    np.testing.assert_allclose(a, numeric, rtol=1e-7, atol=1e-9)


def test_full_load_steady_rise_is_51_96_k() -> None:
    # a = 7.75^2*3.43 + 0.0041*86^2, c = 4.33*(1 + 0.0028*86) - 7.75^2*3.43*0.004
    ss = steady_state(MotorParameters(), 7.75)
    assert ss.speed_rad_s == pytest.approx(86.04, abs=0.01)
    assert ss.rise_k == pytest.approx(51.96, abs=0.01)


def test_steady_state_is_a_fixed_point_of_the_model() -> None:
    p = MotorParameters()
    ss = steady_state(p, 6.0, load_torque_nm=1.5)
    np.testing.assert_allclose(model_rhs(ss.state(4), ss.voltage_v, p), 0.0, atol=1e-12)
    np.testing.assert_allclose(
        model_rhs(ss.state(3), ss.voltage_v, p, load_torque_nm=1.5), 0.0, atol=1e-12
    )


def test_steady_state_refuses_runaway() -> None:
    with pytest.raises(ValueError, match="current_a: 60 A gives thermal runaway"):
        steady_state(MotorParameters(), 60)


def test_load_torque_state_decelerates() -> None:
    p = MotorParameters()
    dx = model_rhs(np.array([0.0, 0.0, 0.0, 3.87]), 0.0, p)
    assert dx[1] == pytest.approx(-10.0)
    assert dx[3] == 0.0
