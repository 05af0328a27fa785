import control
import numpy as np
import pytest

from dcmonitor.physics.model import jacobian
from dcmonitor.physics.observability import observability, observability_matrix
from dcmonitor.physics.parameters import MotorParameters


@pytest.mark.parametrize("ia", [7.75, 0.4, -5.0, 1e-3])
def test_full_rank_with_current(ia: float) -> None:
    obs = observability(np.array([ia, 86.0, 40.0]), MotorParameters())
    assert obs.rank == 3
    assert obs.full_rank


def test_rank_two_at_zero_current() -> None:
    obs = observability(np.array([0.0, 86.0, 40.0]), MotorParameters())
    assert obs.rank == 2
    assert obs.smallest_singular_value == 0.0


def test_smallest_singular_value_grows_with_current() -> None:
    p = MotorParameters()
    svs = [observability(np.array([i, 86.0, 40.0]), p).smallest_singular_value for i in (0.1, 1, 8)]
    assert svs[0] < svs[1] < svs[2]


@pytest.mark.parametrize("x", [[7.75, 86.0, 51.96], [0.0, 30.0, 10.0], [2.0, 50.0, 20.0, 1.0]])
def test_matrix_matches_python_control(x: list[float]) -> None:
    xa = np.array(x)
    a = jacobian(xa, MotorParameters())
    c = np.zeros((1, xa.size))
    c[0, 0] = 1.0
    np.testing.assert_allclose(observability_matrix(a, c), control.obsv(a, c), rtol=1e-14)
    assert observability(xa, MotorParameters()).rank == np.linalg.matrix_rank(control.obsv(a, c))
