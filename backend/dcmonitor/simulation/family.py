"""A family of randomised plants: motors the estimator was not built around.

The estimator is configured with the nominal motor (the paper's, what a
nameplate and the paper would give); each plant of the family differs from
it as real motors of one type do, and its thermal truth is a two-node
network, not the estimator's single node:

- electrical and mechanical: ``Ra0`` +-8 %, ``La`` +-20 %, ``ke = kt`` +-3 %,
  ``J`` +-30 %, the motor's own friction +-50 %;
- thermal: ``H``, ``k0``, ``kT``, ``k_ir`` +-30 % each, the winding's share
  of the capacity 0.1-0.5, the winding-core conductance 15-120 W/K (widened from
  0.25-0.5 and 35-100 W/K when an independent simulator's motor fell outside them),
  a slow ambient drift;
- converter: a thyristor bridge with a choke of 0-150 mH (or none), mains 50 Hz,
  or (one plant in four) a PWM chopper at 2-10 kHz with 1-3 us dead time, its
  carrier at a random phase and never locked to the gateway's clock;
- gateway: a sample clock 5-60 ppm off true time, either sign.

Each plant runs some of the :data:`DUTIES`; a member is ``(plant seed, duty)``.
Plant seeds split into a tuning set and a held-out set (:func:`split`): tune
on the first, report the second. Everything is drawn from the seed alone, so
a member is the same on every machine. Times in s, speeds rad/s, rises K.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from dcmonitor.physics.parameters import MotorParameters
from dcmonitor.simulation.plant import (
    AmbientDrift,
    Chopper,
    Converter,
    Gateway,
    PlantParameters,
    ThermalNetwork,
    VentilationFault,
)
from dcmonitor.simulation.scenarios import PAPER_LOAD_NM_S, PAPER_SPEED, erratic_schedule
from dcmonitor.simulation.schedule import Segment

MIN = 60.0
#: The motor the estimator is given for every member.
NOMINAL = MotorParameters()
#: Half-width of the uniform spread of ``Ra0`` about the nominal, relative, 1 (4.6 % as a
#: standard uncertainty: the estimator's default ``ra0_relative_sd`` is 5 %).
RA0_SPREAD = 0.08
#: When the ventilation fails in the ``ventilation-failure`` duty, s.
FAULT_AT_S = 70 * MIN

Split = Literal["tuning", "held-out"]


@dataclass(frozen=True)
class Duty:
    """What a plant is asked to do: schedule, duration, initial state, fault."""

    description: str
    duration_s: float
    segments: Callable[[int], list[Segment]]  # from the member's seed
    initial_rise_k: float = 0.0
    fault: VentilationFault | None = None


def _paper(t: float = 0.0) -> Segment:
    return Segment(t, speed_ref_rad_s=PAPER_SPEED, load_nm_s_per_rad=PAPER_LOAD_NM_S)


def _stop(t: float) -> Segment:
    return Segment(t, enabled=False, load_nm_s_per_rad=PAPER_LOAD_NM_S)


DUTIES: dict[str, Duty] = {
    "heating": Duty(
        "the paper's full load from cold (86 rad/s, about 7.75 A)", 60 * MIN, lambda s: [_paper()]
    ),  # fmt: skip
    "heating-stop-heating": Duty(
        "full load 30 min, stopped 20 min, full load 30 min",
        80 * MIN,
        lambda s: [_paper(), _stop(30 * MIN), _paper(50 * MIN)],
    ),  # fmt: skip
    "erratic": Duty(
        "random speed and load steps with stops",
        60 * MIN,
        lambda s: erratic_schedule(1000 + s, 60 * MIN),
    ),  # fmt: skip
    "low-speed-high-current": Duty(
        "15 rad/s against 9 N*m: about 10 A with little fan cooling",
        40 * MIN,
        lambda s: [Segment(0.0, speed_ref_rad_s=15.0, load_nm=9.0)],
    ),  # fmt: skip
    "hot-start": Duty(
        "full load from 40 K above ambient; the estimator starts cold",
        40 * MIN,
        lambda s: [_paper()],
        initial_rise_k=40.0,
    ),  # fmt: skip
    "ventilation-failure": Duty(
        "full load; at 70 min the heat transfer drops 20 % and the fan effect is lost",
        110 * MIN,
        lambda s: [_paper()],
        fault=VentilationFault(start_s=FAULT_AT_S, conductance_factor=0.8, fan_factor=0.0),
    ),  # fmt: skip
}


def split(seed: int) -> Split:
    """Two plant seeds in five tune the estimator; the other three are held out."""
    return "tuning" if seed % 5 in (0, 1) else "held-out"


def plant(seed: int) -> PlantParameters:
    """The plant of ``seed``: the nominal motor with the family's spreads (see module doc)."""
    rng = np.random.default_rng([20261215, seed])

    def spread(rel: float) -> float:
        return float(rng.uniform(1.0 - rel, 1.0 + rel))

    n = NOMINAL
    ke = n.ke * spread(0.03)
    motor = n.model_copy(
        update={
            "Ra0": n.Ra0 * spread(RA0_SPREAD),
            "La": n.La * spread(0.20),
            "ke": ke,
            "kt": ke,
            "J": n.J * spread(0.30),
            "H": n.H * spread(0.30),
            "k0": n.k0 * spread(0.30),
            "kT": n.kT * spread(0.30),
            "k_ir": n.k_ir * spread(0.30),
        }
    )
    thermal = ThermalNetwork(
        winding_share=float(rng.uniform(0.1, 0.5)),
        winding_to_core_w_per_k=float(rng.uniform(15.0, 120.0)),
    )
    choke = float(rng.choice([0.0, 0.0, 0.05, 0.1, 0.15]))
    ppm = float(rng.uniform(5.0, 60.0) * rng.choice([-1.0, 1.0]))
    drift = AmbientDrift(rate_k_per_h=float(rng.uniform(-1.0, 1.0)))
    # Drawn after the rest, so that adding the chopper left the other draws as they were.
    converter: Converter | Chopper = Converter(choke_h=choke)
    if rng.random() < 0.25:
        converter = Chopper(
            carrier_hz=float(rng.uniform(2000.0, 10000.0)),
            dead_time_s=float(rng.uniform(1e-6, 3e-6)),
            carrier_phase=float(rng.random()),
        )
    return PlantParameters(
        motor=motor,
        motor_friction_nm_s=0.005 * spread(0.5),
        thermal=thermal,
        converter=converter,
        gateway=Gateway(clock_error_ppm=ppm),
        ambient_drift=drift,
    )


@dataclass(frozen=True)
class Member:
    """One run of the family: a plant and a duty."""

    seed: int
    duty_name: str
    plant: PlantParameters
    duty: Duty

    @property
    def split(self) -> Split:
        return split(self.seed)

    @property
    def name(self) -> str:
        return f"{self.duty_name}#{self.seed}"

    def segments(self) -> list[Segment]:
        return self.duty.segments(self.seed)

    def plant_for_run(self) -> PlantParameters:
        """The plant with the duty's fault scheduled."""
        if self.duty.fault is None:
            return self.plant
        return self.plant.model_copy(update={"ventilation_fault": self.duty.fault})


def member(seed: int, duty_name: str) -> Member:
    """The member running duty ``duty_name`` on the plant of ``seed``."""
    return Member(seed, duty_name, plant(seed), DUTIES[duty_name])


#: Rises above ambient at which the warm-install duty's motors are when monitoring starts, K.
WARM_INSTALL_RISES_K = (0.0, 15.0, 25.0, 35.0)


def warm_install(seed: int, rise_k: float) -> Member:
    """The plant of ``seed`` installed ``rise_k`` K warm (winding and core), standing, then
    the paper's full load for 40 min: a drive registered on a running plant. Not one of
    :data:`DUTIES` (so the family's rotation is as it was); name ``warm-install-<rise>K``."""
    duty = Duty(f"full load from {rise_k:g} K above ambient, registered then", 40 * MIN,
                lambda s: [_paper()], initial_rise_k=rise_k)  # fmt: skip
    return Member(seed, f"warm-install-{rise_k:g}K", plant(seed), duty)


def members(n_plants: int = 40, duties_per_plant: int = 3, first_seed: int = 0) -> list[Member]:
    """The family: ``n_plants`` plants, each running ``duties_per_plant`` of :data:`DUTIES`.

    Duties rotate with the seed (``seed + j``), so every duty gets the same
    number of plants in every six consecutive seeds, each in another company.
    """
    names = list(DUTIES)
    out = []
    for seed in range(first_seed, first_seed + n_plants):
        p = plant(seed)
        for j in range(duties_per_plant):
            name = names[(seed + j) % len(names)]
            out.append(Member(seed, name, p, DUTIES[name]))
    return out
