"""Run a named scenario on its plant: ``run_scenario("paper-heating", fs_hz=1000)``."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dcmonitor.simulation import drive as dk
from dcmonitor.simulation.ripple_plant import synthetic_run
from dcmonitor.simulation.scenarios import SCENARIOS, Scenario
from dcmonitor.simulation.simulator import Simulation, simulate


def scenario(name: str) -> Scenario:
    """The scenario called ``name``; ``KeyError`` naming the known ones otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        known = ", ".join(sorted(SCENARIOS))
        raise KeyError(f"scenario: unknown {name!r} (known: {known})") from None


def run_scenario(
    name: str,
    fs_hz: float = 1000.0,
    duration_s: float | None = None,
    seed: int = 1,
    progress: Callable[[float], None] | None = None,
) -> Simulation:
    """Simulate scenario ``name`` (its own duration unless ``duration_s`` is given)."""
    sc = scenario(name)
    duration = sc.duration_s if duration_s is None else duration_s
    if sc.ripple_plant is None:
        return simulate(
            sc.plant, sc.segments, duration, fs_hz, seed,
            initial_rise_k=sc.initial_rise_k, progress=progress,
        )  # fmt: skip
    run = synthetic_run(
        sc.plant.motor, duration, fs_hz=fs_hz, noise_seed=seed,
        x0=(0.0, 0.0, sc.initial_rise_k), **sc.ripple_plant,
    )  # fmt: skip
    per_s = int(round(fs_hz))
    ends = np.arange(per_s - 1, run.t.size, per_s)
    truth = np.full((ends.size, dk.N_TRUTH), np.nan)
    blocks = run.ia[: ends.size * per_s].reshape(ends.size, per_s)
    truth[:, dk.TR_T] = run.t[ends]
    truth[:, dk.TR_OMEGA] = run.truth[ends, 1]
    truth[:, dk.TR_THETA_W] = run.truth[ends, 2]
    truth[:, dk.TR_THETA_C] = run.truth[ends, 2]
    truth[:, dk.TR_IA_MEAN] = blocks.mean(axis=1)
    truth[:, dk.TR_IA_RMS] = np.sqrt((blocks**2).mean(axis=1))
    truth[:, dk.TR_TL] = sc.plant.motor.b * run.truth[ends, 1]
    truth[:, dk.TR_VA_MEAN] = run.va[: ends.size * per_s].reshape(ends.size, per_s).mean(axis=1)
    truth[:, dk.TR_CONDUCTING] = 1.0
    truth[:, dk.TR_AMBIENT] = 0.0
    final = np.array([*run.truth[-1], run.truth[-1, 2]])
    return Simulation(run.t, run.va, run.ia, truth, run.va, run.ia, np.zeros(dk.N_ENERGY), final)
