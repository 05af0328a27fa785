"""Faults of the current channel, injected into samples for the plausibility checks."""

from __future__ import annotations

import numpy as np
import pytest

from dcmonitor.simulation.sensor_faults import SensorFault, inject

T = np.arange(1, 3001) * 1e-3  # 3 s at 1 kHz
VA = 100.0 + 60.0 * np.sin(2 * np.pi * 100.0 * T)
IA = 5.0 + 2.0 * np.sin(2 * np.pi * 100.0 * T - 1.0)
INSIDE = (T >= 1.0) & (T < 2.0)


def test_inputs_are_untouched_and_outside_the_window_nothing_changes() -> None:
    va0, ia0 = VA.copy(), IA.copy()
    for kind in ("frozen", "flat_top", "sign_swap", "dropout"):
        va, ia = inject(T, VA, IA, SensorFault(kind, 1.0, 2.0, voltage_v=220.0))  # type: ignore[arg-type]
        np.testing.assert_array_equal(ia[~INSIDE], IA[~INSIDE])
        np.testing.assert_array_equal(va[~INSIDE], VA[~INSIDE])
    np.testing.assert_array_equal(VA, va0)
    np.testing.assert_array_equal(IA, ia0)


def test_frozen_repeats_the_last_sample_or_a_given_value() -> None:
    _, ia = inject(T, VA, IA, SensorFault("frozen", 1.0, 2.0))
    assert set(ia[INSIDE]) == {IA[np.flatnonzero(INSIDE)[0] - 1]}
    _, ia = inject(T, VA, IA, SensorFault("frozen", 1.0, 2.0, value_a=0.0))
    assert set(ia[INSIDE]) == {0.0}


def test_flat_top_saturates_at_a_fraction_of_the_peak_before() -> None:
    _, ia = inject(T, VA, IA, SensorFault("flat_top", 1.0, 2.0, level_fraction=0.8))
    level = 0.8 * np.abs(IA[(T >= 0.0) & (T < 1.0)]).max()
    assert ia[INSIDE].max() == pytest.approx(level)
    np.testing.assert_array_equal(ia[INSIDE], np.minimum(IA[INSIDE], level))
    _, ia = inject(T, VA, IA, SensorFault("flat_top", 1.0, 2.0, level_a=4.0))
    assert ia[INSIDE].max() == 4.0 and ia[INSIDE].min() == IA[INSIDE].min()


def test_sign_swap_and_dropout() -> None:
    _, ia = inject(T, VA, IA, SensorFault("sign_swap", 1.0, 2.0))
    np.testing.assert_array_equal(ia[INSIDE], -IA[INSIDE])
    va, ia = inject(T, VA, IA, SensorFault("dropout", 1.0, 2.0, noise_a=0.05, seed=3))
    assert abs(ia[INSIDE].mean()) < 0.01 and 0.04 < ia[INSIDE].std() < 0.06
    np.testing.assert_array_equal(va, VA)  # the voltage goes on
    va, ia = inject(T, VA, IA, SensorFault("dropout", 1.0, 2.0, voltage_v=220.0))
    assert abs(va[INSIDE].mean() - 220.0) < 0.1 and va[INSIDE].std() < 1.0
    again = inject(T, VA, IA, SensorFault("dropout", 1.0, 2.0, voltage_v=220.0))
    np.testing.assert_array_equal(again[1], ia)  # deterministic by seed


def test_an_unknown_kind_is_refused() -> None:
    with pytest.raises(ValueError, match="^kind: unknown fault 'stuck'"):
        inject(T, VA, IA, SensorFault("stuck", 1.0, 2.0))  # type: ignore[arg-type]
