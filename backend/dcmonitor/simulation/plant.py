"""Parameters of the simulated drive: motor, thermal truth, converter, controller, gateway.

The simulator shares *parameters* with the estimator (``MotorParameters``),
never its functions: the plant has its own equations, its own thermal
network (a two-node winding/core model by default, which is not the
estimator's single node) and a converter the estimator knows nothing about:
a thyristor bridge on the mains (:class:`Converter`) or a PWM chopper on a
DC link (:class:`Chopper`), told apart by their ``kind``.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from dcmonitor.physics.parameters import MotorParameters


class ThermalNetwork(BaseModel):
    """Thermal truth of the armature.

    ``two_node``: winding (capacity ``winding_share * H``) heated by the copper
    loss, coupled by ``winding_to_core_w_per_k`` to the core (the rest of
    ``H``), which takes the iron loss and is cooled to ambient by
    ``k0_core * (1 + kT * |omega|)``. ``k0_core`` defaults so that the
    winding's steady rise at the paper's full load equals the single-node
    model's. ``single_node``: the estimator's own model (motor's k0, kT, H).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["two_node", "single_node"] = "two_node"
    winding_share: float = Field(0.35, gt=0, lt=1, description="winding part of H, 1")
    winding_to_core_w_per_k: float = Field(60.0, gt=0, description="winding-core conductance, W/K")
    k0_core_w_per_k: float | None = Field(
        None, gt=0, description="core-ambient conductance at rest, W/K (None: matched)"
    )


class VentilationFault(BaseModel):
    """Clogged vents or a dead fan from ``start_s`` on (true time, s).

    The core's heat transfer to ambient at rest is scaled by
    ``conductance_factor`` and the fan effect (``kT``) by ``fan_factor``: a
    dead shaft fan is ``fan_factor = 0``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    start_s: float = Field(ge=0, description="when the fault appears, s")
    conductance_factor: float = Field(0.8, gt=0, le=2, description="k0 multiplier, 1")
    fan_factor: float = Field(0.0, ge=0, le=2, description="kT multiplier, 1")


class AmbientDrift(BaseModel):
    """The air around the motor: ``ambient(t) = ambient_c + rate t + swing sin(2 pi t/period)``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rate_k_per_h: float = Field(0.0, ge=-20, le=20, description="linear drift, K/h")
    swing_k: float = Field(0.0, ge=0, le=30, description="amplitude of the periodic part, K")
    period_s: float = Field(86400.0, gt=0, description="period of the periodic part, s")


class Converter(BaseModel):
    """Single-phase fully-controlled thyristor bridge on the mains (model.md §9)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["thyristor"] = Field("thyristor", description="converter type (no unit)")
    mains_v_rms: float = Field(280.0, gt=0, description="mains voltage, V rms")
    mains_hz: float = Field(50.0, gt=0, description="mains frequency, Hz")
    choke_h: float = Field(0.0, ge=0, description="series smoothing choke outside the motor, H")
    alpha_min_deg: float = Field(5.0, ge=0, lt=90, description="earliest firing angle, deg")
    alpha_max_deg: float = Field(165.0, gt=90, lt=180, description="latest firing angle, deg")

    @property
    def peak_v(self) -> float:
        return math.sqrt(2.0) * self.mains_v_rms


class Chopper(BaseModel):
    """Four-quadrant PWM chopper (H-bridge) on a stiff DC link (see ``chopper.py``).

    Unipolar (three-level) modulation against a symmetric triangle carrier
    running on true time, never locked to the gateway's sample clock; each
    leg transition waits ``dead_time_s`` with both switches of the leg off.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    kind: Literal["chopper"] = Field("chopper", description="converter type (no unit)")
    dc_link_v: float = Field(300.0, gt=0, description="DC link voltage, V")
    carrier_hz: float = Field(
        10_000.0, ge=1_000, le=20_000, description="triangle carrier frequency, Hz"
    )
    dead_time_s: float = Field(
        2e-6, ge=0, description="both switches of a leg off at each transition, s"
    )
    carrier_phase: float = Field(
        0.0, ge=0, le=1, description="carrier phase at t = 0, fraction of a period (1)"
    )
    choke_h: float = Field(0.0, ge=0, description="series smoothing choke outside the motor, H")

    @field_validator("dead_time_s")
    @classmethod
    def _dead_time_fits_the_carrier(cls, value: float, info: ValidationInfo) -> float:
        carrier_hz = info.data.get("carrier_hz")
        if carrier_hz is not None and value > 0.05 / carrier_hz:
            raise ValueError(
                f"dead_time_s: {value:g} s is more than 5 % of the carrier period "
                f"({1.0 / carrier_hz:g} s)"
            )
        return value


class Controller(BaseModel):
    """Cascaded speed and current PI acting on the true speed and mean current.

    Executed once per mains half-cycle (at each firing decision); cosine
    firing control: ``cos(alpha) = v_ref / (2 Vm / pi)``. A :class:`Chopper`
    runs it once per carrier period with a current reference within
    ``+-current_limit_a`` (it can brake) and modulation index ``v_ref / Vdc``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    speed_kp_a_per_rad_s: float = Field(2.0, ge=0)
    speed_ki_a_per_rad: float = Field(4.0, ge=0)
    current_limit_a: float = Field(15.0, gt=0, description="current reference limit, A")
    current_kp_v_per_a: float = Field(8.0, ge=0)
    current_ki_v_per_a_s: float = Field(400.0, ge=0)
    speed_ramp_rad_s2: float = Field(20.0, gt=0, description="speed reference ramp, rad/s^2")


class Gateway(BaseModel):
    """The measurement chain: what a gateway's ADC delivers (model.md §9)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    sample_semantics: Literal["interval_mean", "instantaneous"] = "interval_mean"
    voltage_noise_v: float = Field(0.5, ge=0, description="noise standard deviation, V")
    current_noise_a: float = Field(0.05, ge=0, description="noise standard deviation, A")
    adc_bits: int = Field(12, ge=4, le=32, description="ADC resolution over the ranges, bits")
    voltage_range_v: float = Field(400.0, gt=0, description="full scale +-, V (clips)")
    current_range_a: float = Field(25.0, gt=0, description="full scale +-, A (clips)")
    clock_error_ppm: float = Field(
        30.0,
        ge=-1000,
        le=1000,
        description="how fast the gateway's sample clock runs against true time, ppm. A "
        "crystal is tens of ppm off and never locked to the mains, so the converter's firing "
        "pattern drifts through the sample grid; at exactly 0 a 1 kHz grid and 50 Hz mains "
        "stay in lock step, which no real plant does",
    )


class PlantParameters(BaseModel):
    """Everything the simulator needs besides the scenario's schedule."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    motor: MotorParameters = Field(default_factory=MotorParameters)
    motor_friction_nm_s: float = Field(
        0.005, ge=0, description="the motor's own viscous friction, N*m*s/rad (load is separate)"
    )
    thermal: ThermalNetwork = Field(default_factory=ThermalNetwork)
    converter: Annotated[Converter | Chopper, Field(discriminator="kind")] = Field(
        default_factory=Converter
    )
    controller: Controller = Field(default_factory=Controller)
    gateway: Gateway = Field(default_factory=Gateway)
    ambient_c: float = Field(
        20.0, description="ambient temperature at t = 0, degC (the reference of every rise)"
    )
    ambient_drift: AmbientDrift = Field(default_factory=AmbientDrift)
    ventilation_fault: VentilationFault | None = None

    def core_conductance_w_per_k(self) -> float:
        """``k0_core`` of the two-node network, W/K (see :class:`ThermalNetwork`)."""
        th, m = self.thermal, self.motor
        if th.k0_core_w_per_k is not None:
            return th.k0_core_w_per_k
        # Match the winding's steady rise to the single node at 7.75 A, 86 rad/s.
        i, w = 7.75, 86.0
        fan = 1.0 + m.kT * w
        theta = (i * i * m.Ra0 + m.k_ir * w * w) / (m.k0 * fan - i * i * m.Ra0 * m.alpha)
        p_cu = i * i * m.Ra0 * (1.0 + m.alpha * theta)
        p_total = p_cu + m.k_ir * w * w
        theta_core = theta - p_cu / th.winding_to_core_w_per_k
        return p_total / (theta_core * fan)
