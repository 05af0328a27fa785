"""The plant family: drawn from the seed alone, spread as documented, split, and rotated duties."""

import numpy as np
import pytest

from dcmonitor.simulation import family


def test_a_plant_is_fixed_by_its_seed() -> None:
    assert family.plant(7) == family.plant(7)
    assert family.plant(7) != family.plant(8)


@pytest.mark.parametrize(
    ("field", "spread"),
    [("Ra0", 0.08), ("La", 0.20), ("ke", 0.03), ("J", 0.30), ("H", 0.30), ("k0", 0.30),
     ("kT", 0.30), ("k_ir", 0.30)],
)  # fmt: skip
def test_parameters_spread_around_the_nominal_motor(field: str, spread: float) -> None:
    ratios = np.array(
        [getattr(family.plant(s).motor, field) / getattr(family.NOMINAL, field) for s in range(40)]
    )
    assert np.all(np.abs(ratios - 1.0) <= spread + 1e-12)
    assert ratios.max() - ratios.min() > spread  # really spread, not all at the nominal


def test_plants_differ_from_the_estimator_in_thermal_structure_and_chain() -> None:
    plants = [family.plant(s) for s in range(40)]
    assert all(p.thermal.kind == "two_node" for p in plants)
    shares = [p.thermal.winding_share for p in plants]
    assert min(shares) >= 0.1 and max(shares) <= 0.5
    assert min(shares) < 0.2  # the range reaches a winding of small share
    g = [p.thermal.winding_to_core_w_per_k for p in plants]
    assert min(g) >= 15.0 and max(g) <= 120.0
    assert min(g) < 30.0 and max(g) > 100.0
    chokes = {p.converter.choke_h for p in plants}
    assert 0.0 in chokes and max(chokes) == 0.15
    ppm = np.array([p.gateway.clock_error_ppm for p in plants])
    assert np.all(np.abs(ppm) >= 5.0) and (ppm < 0).any() and (ppm > 0).any()
    for p in plants:
        assert p.motor.kt == p.motor.ke


def test_split_holds_out_three_seeds_in_five() -> None:
    splits = [family.split(s) for s in range(40)]
    assert splits.count("held-out") == 24 and splits.count("tuning") == 16


def test_duties_rotate_so_each_gets_the_same_share() -> None:
    ms = family.members()
    assert len(ms) == 120
    counts = [sum(m.duty_name == d for m in ms) for d in family.DUTIES]
    assert min(counts) >= 19 and max(counts) <= 21  # equal in every six consecutive seeds
    six = family.members(n_plants=6)
    assert {sum(m.duty_name == d for m in six) for d in family.DUTIES} == {3}
    held = [m for m in ms if m.split == "held-out"]
    per_duty = [sum(m.duty_name == d for m in held) for d in family.DUTIES]
    assert min(per_duty) >= 10
    assert len({m.name for m in ms}) == 120


def test_ventilation_failure_schedules_its_fault_on_the_run_only() -> None:
    m = family.member(3, "ventilation-failure")
    assert m.plant.ventilation_fault is None
    fault = m.plant_for_run().ventilation_fault
    assert fault is not None and fault.start_s == family.FAULT_AT_S
    assert family.member(3, "heating").plant_for_run().ventilation_fault is None
