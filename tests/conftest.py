"""Shared fixtures (the plant itself lives in ``synthetic.py``)."""

from __future__ import annotations

import pytest

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import SyntheticRun, synthetic_run


@pytest.fixture(scope="session")
def paper_motor() -> MotorParameters:
    return MotorParameters()


@pytest.fixture(scope="session")
def short_run(paper_motor: MotorParameters) -> SyntheticRun:
    """10 s at 1 kHz from rest, noisy: 10^4 samples through start-up and ripple."""
    return synthetic_run(paper_motor, 10.0, noise_seed=1)
