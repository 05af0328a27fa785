"""Shared fixtures (the plant itself lives in ``synthetic.py``)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from playwright.sync_api import Browser, sync_playwright

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.ripple_plant import SyntheticRun, synthetic_run


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels() -> None:
    """Every kernel a batch runs compiled into numba's cache on disk before any test, as
    `dcmonitor serve` does before its port opens: the servers the tests start then load
    it in a second. Compiling afresh (a new checkout) took longer than a server start's
    timeout on a slow hour of this machine."""
    from dcmonitor.service.app import warm_up_kernels

    warm_up_kernels()


@pytest.fixture(scope="session")
def paper_motor() -> MotorParameters:
    return MotorParameters()


@pytest.fixture(scope="session")
def short_run(paper_motor: MotorParameters) -> SyntheticRun:
    """10 s at 1 kHz from rest, noisy: 10^4 samples through start-up and ripple."""
    return synthetic_run(paper_motor, 10.0, noise_seed=1)


@pytest.fixture(scope="session")
def browser() -> Iterator[Browser]:
    """Debian's Chromium, headless, for every browser test of the session (one Playwright:
    its sync API keeps an event loop on this thread while it runs)."""
    from browser_fleet import CHROMIUM, CHROMIUM_ARGS

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()
