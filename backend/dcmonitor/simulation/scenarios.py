"""Named scenarios: the paper's experiments and the duty a product must survive.

Each scenario is deterministic: its schedule is fixed or drawn from its own
seed, and the measurement noise comes from the seed given to ``simulate``.
Times in s, speeds in rad/s, torques in N*m, temperatures in K above ambient.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.plant import Converter, Gateway, PlantParameters
from dcmonitor.simulation.schedule import Segment

#: The paper's load: generator into resistors, proportional to speed, so that
#: friction plus load is the paper's b = 0.0842 N*m*s/rad (7.75 A at 86 rad/s).
PAPER_LOAD_NM_S = MotorParameters().b - PlantParameters().motor_friction_nm_s
PAPER_SPEED = 86.0
CHOKE = Converter(choke_h=0.15)  # the paper's continuous conduction


@dataclass(frozen=True)
class Scenario:
    """A plant, what it is asked to do, and for how long."""

    description: str
    duration_s: float
    segments: list[Segment]
    plant: PlantParameters = field(default_factory=PlantParameters)
    initial_rise_k: float = 0.0
    #: The motor the estimator is configured with, when it differs from the plant's.
    configured_motor: MotorParameters | None = None
    #: Keyword arguments for the smooth-ripple plant instead of the thyristor drive.
    ripple_plant: dict[str, Any] | None = None
    #: The operator declares a cold start (the motor is at ambient at t = 0).
    cold_start: bool = False


def erratic_schedule(seed: int, duration_s: float, hold_s: tuple[float, float] = (20.0, 240.0),
                     stop_s: tuple[float, float] = (30.0, 300.0)) -> list[Segment]:  # fmt: skip
    """Random speed and load steps with stops: a crane, a mixer, a test bench. Each
    setpoint holds ``hold_s`` (s, uniform between the two), each stop ``stop_s``."""
    rng = np.random.default_rng(seed)
    segs: list[Segment] = []
    t = 0.0
    while t < duration_s:
        if segs and rng.random() < 0.2:
            segs.append(Segment(t, enabled=False, load_nm=1.0))
            t += float(rng.uniform(*stop_s))
            continue
        speed = float(rng.uniform(20.0, 100.0))
        visc = float(rng.uniform(0.0, 0.08))
        const = float(rng.uniform(0.0, 6.0))
        segs.append(Segment(t, speed_ref_rad_s=speed, load_nm_s_per_rad=visc, load_nm=const))
        t += float(rng.uniform(*hold_s))
    return segs


def growing_press_schedule(duration_s: float, light_s: float = 120.0) -> list[Segment]:
    """A press at 60 rad/s, one stroke a minute: for ``light_s`` 20 s under 7 N·m, then
    45 s under 13 N·m (a heavier die, a longer stroke), each followed by 1 N·m. A duty
    that was safe and, repeated, now trips the motor."""
    segs: list[Segment] = []
    t = 0.0
    while t < duration_s:
        on, load = (20.0, 7.0) if t < light_s else (45.0, 13.0)
        segs.append(Segment(t, speed_ref_rad_s=60.0, load_nm=load))
        segs.append(Segment(t + on, speed_ref_rad_s=60.0, load_nm=1.0))
        t += 60.0
    return segs


def _paper(**kw: Any) -> Segment:
    return Segment(0.0, speed_ref_rad_s=PAPER_SPEED, load_nm_s_per_rad=PAPER_LOAD_NM_S, **kw)


MIN = 60.0
SCENARIOS: dict[str, Scenario] = {
    "paper-heating": Scenario(
        "the paper's heating run (Figs. 5-6): 86 rad/s at full load (7.75 A), choke, from cold",
        150 * MIN,
        [_paper()],
        PlantParameters(converter=CHOKE),
    ),
    "paper-heating-locked": Scenario(
        "the paper's heating run with the gateway's sample clock locked to the mains "
        "(0 ppm): the firing pattern stays at one sub-sample phase",
        60 * MIN,
        [_paper()],
        PlantParameters(converter=CHOKE, gateway=Gateway(clock_error_ppm=0.0)),
    ),
    "paper-cycle": Scenario(
        "the paper's heating-cooling cycle (Fig. 8): 160 min on, 60 min off, 120 min on",
        340 * MIN,
        [
            _paper(),
            Segment(160 * MIN, enabled=False, load_nm_s_per_rad=PAPER_LOAD_NM_S),
            Segment(220 * MIN, speed_ref_rad_s=PAPER_SPEED, load_nm_s_per_rad=PAPER_LOAD_NM_S),
        ],
        PlantParameters(converter=CHOKE),
    ),
    "cooling-at-rest": Scenario(
        "cooling at rest (Fig. 7): 10 min at full load from 50 K, then stopped for 60 min",
        70 * MIN,
        [_paper(), Segment(10 * MIN, enabled=False, load_nm_s_per_rad=PAPER_LOAD_NM_S)],
        PlantParameters(converter=CHOKE),
        initial_rise_k=50.0,
    ),
    "erratic": Scenario(
        "erratic duty: random speed (20-100 rad/s) and load steps every 20-240 s, stops, "
        "no choke (discontinuous conduction)",
        120 * MIN,
        erratic_schedule(11, 120 * MIN),
    ),
    "low-speed-high-current": Scenario(
        "15 rad/s against 9 N*m (about 10 A, little fan cooling), no choke",
        90 * MIN,
        [Segment(0.0, speed_ref_rad_s=15.0, load_nm=9.0)],
    ),
    "hot-start": Scenario(
        "the paper's full load starting 45 K above ambient; the estimator assumes cold",
        60 * MIN,
        [_paper()],
        PlantParameters(converter=CHOKE),
        initial_rise_k=45.0,
    ),
    "parameter-mismatch": Scenario(
        "the paper's heating run with the plant's Ra0 6 % and ke 3 % above the configured "
        "motor, from a declared cold start",
        90 * MIN,
        [_paper()],
        PlantParameters(
            converter=CHOKE,
            motor=MotorParameters(Ra0=3.43 * 1.06, ke=0.9348 * 1.03, kt=0.9348 * 1.03),
        ),
        configured_motor=MotorParameters(),
        cold_start=True,
    ),
    "ripple-heating": Scenario(
        "smooth-ripple plant (no converter): 107 V mean with 60 V 100 Hz ripple, from cold",
        30 * MIN,
        [],
        ripple_plant={"vdc_v": 107.0, "ripple_v": 60.0},
    ),
}
