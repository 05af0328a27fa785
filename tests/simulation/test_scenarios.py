"""Every named scenario runs, deterministically, on its plant."""

import numpy as np
import pytest

from dcmonitor.simulation.runner import run_scenario, scenario
from dcmonitor.simulation.scenarios import SCENARIOS, erratic_schedule


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_scenario_runs_and_repeats(name: str) -> None:
    a = run_scenario(name, duration_s=5.0, seed=2)
    b = run_scenario(name, duration_s=5.0, seed=2)
    assert a.t.size == 5000
    assert a.truth.shape[0] == 5
    np.testing.assert_array_equal(a.va, b.va)
    np.testing.assert_array_equal(a.ia, b.ia)
    assert np.all(np.isfinite(a.truth[:, :8]))  # the firing angle is NaN without a converter


def test_hot_start_begins_hot() -> None:
    sim = run_scenario("hot-start", duration_s=2.0)
    assert sim.truth_column("theta_w")[0] == pytest.approx(45.0, abs=0.5)


def testerratic_schedule_schedule_is_fixed_by_its_seed() -> None:
    assert erratic_schedule(11, 3600.0) == erratic_schedule(11, 3600.0)
    assert erratic_schedule(11, 3600.0) != erratic_schedule(12, 3600.0)
    stops = [s for s in erratic_schedule(11, 7200.0) if not s.enabled]
    assert len(stops) >= 3


def test_unknown_scenario_names_the_known_ones() -> None:
    with pytest.raises(KeyError, match="scenario: unknown 'nope' \\(known: cooling-at-rest, "):
        scenario("nope")
