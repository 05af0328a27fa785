"""Estimator settings: model order, discretisation, noise densities, safeguards.

Noise is stated as continuous-time spectral densities so that the filter's
behaviour does not depend on the sample rate; the kernel converts them with
each step's actual interval ``h``: ``Q_d = Qc * h`` and ``R_d = Rc / h``.

The current, speed and measurement noise restate the paper's per-sample
tuning (R = 0.65, Q00 = 0.2, Q11 = 1e-3, P(0) = diag(1, 10, .)) at a
reference sample interval of 1 ms. The model order, the temperature noise,
the initial temperature variance and the load-torque noise were chosen by the
accuracy study (``make accuracy``, README), on the tuning half of a family
of randomised plants (``simulation/family.py``):

- load torque as a state: the only filter that holds under erratic duty and
  at low speed;
- the inductance ratio as a state: with ``La`` 20 % off, a filter that
  trusts it reads the resistance from the ripple 5-10 % off, 20-40 K;
- a temperature density of 3e-3 K^2/s: the filter follows the resistance
  within minutes rather than its single-node thermal model, which a real
  motor (two nodes, parameters 30 % off, a blocked vent) never obeys; 1e-4,
  the previous default, left 5-9 K after a ventilation fault, 1e-2 is noisier;
- an initial temperature variance of 100 K^2: a monitor switched on may
  find the motor warm;
- the data-quality thresholds (``implausible_nis`` ... ``plausibility_grace_s``)
  from the healthy maxima and the faulted values of the checks' statistics on
  the named scenarios and the family (README, "Data quality"): a window mean NIS
  of 1.0 against a healthy 0.69 and faults from 1.2 up.

:data:`PAPER_TUNING` restores the paper's filter.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

PAPER_SAMPLE_INTERVAL_S = 1e-3

Discretisation = Literal["crank_nicolson", "trapezoid", "zoh"]
SampleSemantics = Literal["interval_mean", "instantaneous"]

#: Instantaneous samples of a thyristor waveform alias the firing edges below this rate.
INSTANTANEOUS_MIN_RATE_HZ = 20_000.0

# Data-quality thresholds, from healthy and faulted runs of the simulator's
# scenarios and plant family (``python -m benchmarks.data_quality``, README "Data quality").
NIS_HOLD = 1.0
NIS_PASS = 0.5
STUCK_STEP_A = 0.5
STUCK_FRACTION = 0.3
FROZEN_S = 0.2
FROZEN_SPAN_V = 10.0
DC_CURRENT_A = 1.0
PERSIST_S = 1.0
CLEAR_S = 1.0
GRACE_S = 2.0
# The winding's range, K above the configured ambient: 20 K below it (an ambient set too
# high, a cold morning) to 200 K above (beyond class H's 180 degC at 40 degC ambient).
RISE_MIN_K = -20.0
RISE_MAX_K = 200.0
RANGE_HOLD_S = 600.0
LOCKED_RIPPLE_SD = 0.025
# A datasheet's Ra0 for one motor of its type: motors of a type spread +-8 % (uniform, the
# plant family's assumption), 4.6 % as a standard uncertainty.
DATASHEET_RA0_SD = 0.05
# Zero-current readings: 3 x the 0.05 A current noise of a 12-bit front end; the EMF to
# 1 V (its 0.5 V voltage noise, doubled); spans of a quarter second.
ZERO_CURRENT_A = 0.15
EMF_SD_V = 1.0
DC_WINDOW_S = 0.25


class EstimatorSettings(BaseModel):
    """How one drive's EKF runs.

    Examples
    --------
    >>> EstimatorSettings().states
    5
    >>> EstimatorSettings(**PAPER_TUNING).q_temperature_k2_per_s
    0.001
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    states: Literal[3, 4, 5] = Field(
        5,
        description="3: the paper's [ia, omega, theta]; 4: adds load torque TL as a random walk; "
        "5: adds the inductance ratio La_configured/La as a random walk (a motor's La is "
        "rarely known to 20 %, and its error biases the temperature read from the ripple)",
    )
    discretisation: Discretisation = Field(
        "crank_nicolson",
        description="crank_nicolson: input as the trapezoid of the two samples bounding each "
        "step (model.md §9) and the electrical equation by the implicit trapezoidal rule; "
        "trapezoid: the same input, every state by forward Euler; zoh: the paper's eqn. 5, "
        "forward Euler holding the earlier sample",
    )
    sample_semantics: SampleSemantics = Field(
        "interval_mean",
        description="interval_mean: each sample is the mean over the interval ending at its "
        "time stamp (integrating ADC); instantaneous: a point sample (aliases below 20 kHz)",
    )
    q_current_a2_per_s: float = Field(0.2 / PAPER_SAMPLE_INTERVAL_S, gt=0, description="A^2/s")
    q_speed_rad2_per_s3: float = Field(
        1e-3 / PAPER_SAMPLE_INTERVAL_S, gt=0, description="(rad/s)^2/s"
    )
    q_temperature_k2_per_s: float = Field(3e-3, gt=0, description="K^2/s")
    q_load_torque_nm2_per_s: float = Field(10.0, gt=0, description="(N*m)^2/s, 4 and 5 states")
    q_inductance_ratio_per_s: float = Field(
        1e-6, gt=0, description="inductance ratio La_configured/La (its variance per s), 1/s"
    )
    r_current_a2_s: float = Field(
        0.65 * PAPER_SAMPLE_INTERVAL_S, gt=0, description="current measurement noise, A^2*s"
    )
    p0_current_a2: float = Field(1.0, gt=0, description="initial variance of ia, A^2")
    p0_speed_rad2_per_s2: float = Field(10.0, gt=0, description="initial variance of omega")
    p0_temperature_k2: float = Field(100.0, gt=0, description="initial variance of theta, K^2")
    p0_load_torque_nm2: float = Field(1.0, gt=0, description="initial variance of TL, (N*m)^2")
    p0_inductance_ratio: float = Field(
        0.0625, gt=0, description="initial variance of the inductance ratio, 1 (0.25^2: La to 25 %)"
    )
    max_step_s: float = Field(
        0.05,
        gt=0,
        le=3600,
        description="longest interval integrated as one step, s; a longer gap re-seeds the "
        "fast states and carries the temperature across by the thermal model",
    )
    current_clip_a: float | None = Field(
        None,
        gt=0,
        description="current at or above which a sample is taken as clipped and not used for "
        "correction, A (None: the front end never clips)",
    )
    ra0_relative_sd: float = Field(
        DATASHEET_RA0_SD,
        ge=0,
        le=0.5,
        description="standard uncertainty of the configured Ra0 relative to its value, 1 (0.05: "
        "a datasheet value for a motor of the type, whose motors spread by +-8 %; 0.005-0.01 "
        "after a cold-start calibration on a thyristor drive, which weighs its reading against "
        "this). The filter cannot see "
        "it (Ra0 and the temperature read from the resistance are one product), so the "
        "reported temperature standard deviation adds (1 + alpha theta) sd / alpha in "
        "quadrature",
    )
    locked_ripple_relative_sd: float = Field(
        LOCKED_RIPPLE_SD,
        ge=0,
        le=0.5,
        description="standard uncertainty of the resistance read from the ripple while the "
        "sample clock is locked to it and no interval without current gives the DC "
        "resistance, relative, 1 (0.025: locked 1 kHz gateways read it 1.3-2.4 % off with a "
        "choke, 7 % without); added to the reported temperature standard deviation like "
        "ra0_relative_sd",
    )
    observable_current_a: float = Field(
        0.1,
        ge=0,
        description="|ia| from which speed and temperature count as observed, A; below it the "
        "filter runs open loop on its model (model.md §5)",
    )
    # -- data quality: implausible samples are held as a prediction (plausibility.py) --
    plausibility_checks: bool = Field(
        True,
        description="check the samples for a frozen, flat-topped, sign-reversed or lost "
        "current channel and hold implausible ones as a prediction (false: the statistics "
        "are still computed and reported, nothing is held)",
    )
    plausibility_window_s: float = Field(
        0.25, gt=0, le=10, description="window over which the checks' statistics are taken, s"
    )
    implausible_nis: float = Field(
        NIS_HOLD,
        gt=0,
        description="window mean of the normalised innovation squared (innovation^2 over the "
        "filter's own innovation variance, 1) above which the samples are held as implausible",
    )
    plausible_nis: float = Field(
        NIS_PASS,
        gt=0,
        description="while held: the check filter's window mean NIS (1) below which the "
        "samples count as plausible again",
    )
    stuck_current_step_a: float = Field(
        STUCK_STEP_A,
        gt=0,
        description="a current sample repeating the previous one bit for bit is stuck when "
        "the filter expected it to move by more than this, A",
    )
    stuck_fraction: float = Field(
        STUCK_FRACTION,
        gt=0,
        le=1,
        description="fraction of a window's samples stuck (1) above which the samples are "
        "held as implausible (flat tops, a frozen channel); they pass again below half of it",
    )
    frozen_current_s: float = Field(
        FROZEN_S,
        gt=0,
        description="a run of bit-identical current samples this long while the voltage "
        "moves is a frozen current channel, s",
    )
    frozen_voltage_span_v: float = Field(
        FROZEN_SPAN_V,
        gt=0,
        description="the voltage moves when its span over the run exceeds this, V "
        "(well above the front end's noise)",
    )
    implausible_dc_current_a: float = Field(
        DC_CURRENT_A,
        gt=0,
        description="while held: when the mean voltage drives more than this DC current "
        "through the held state, none measured (below observable_current_a) or a current of "
        "the other sign is implausible, A",
    )
    implausible_persist_s: float = Field(
        PERSIST_S,
        ge=0,
        description="a hold whose checks still fail after this long is flagged implausible, s",
    )
    plausible_clear_s: float = Field(
        CLEAR_S,
        ge=0,
        description="every check passing this long ends a hold; the filter resumes as after "
        "a gap, s",
    )
    plausibility_grace_s: float = Field(
        GRACE_S,
        ge=0,
        description="the innovation check waits this long after a start, a gap or a resume "
        "(the filter converges), s",
    )
    min_rise_k: float = Field(
        RISE_MIN_K,
        lt=0,
        ge=-100,
        description="lowest armature temperature rise above the configured ambient the "
        "winding can have, K, before the Ra0 uncertainty (the range is widened by the rise "
        "error 2.5 ra0_relative_sd reads as: -31.5..222.5 K with the defaults): the "
        "filter's estimate is kept at or above it, and samples that ask for less (point "
        "samples where interval means are configured, another motor, a converter the model "
        "does not explain) are held and flagged out of range",
    )
    max_rise_k: float = Field(
        RISE_MAX_K,
        gt=0,
        le=400,
        description="highest armature temperature rise the winding can have, K (above every "
        "insulation class's limit: a winding this hot has failed); as ``min_rise_k``",
    )
    zero_current_readings: bool = Field(
        True,
        description="read the EMF where no current flows (an interval and both its "
        "neighbours below zero_current_a: the terminal voltage is then ke omega), and the DC "
        "resistance between such intervals (zero_current.py); false: the filter reads the "
        "resistance from the ripple only",
    )
    zero_current_a: float = Field(
        ZERO_CURRENT_A,
        gt=0,
        description="|ia| below which an interval mean carries no current, A (three times the "
        "front end's current noise)",
    )
    emf_voltage_sd_v: float = Field(
        EMF_SD_V,
        gt=0,
        description="standard deviation of an EMF reading in an interval without current, V "
        "(the front end's voltage noise, with room for a residual current)",
    )
    dc_resistance_window_s: float = Field(
        DC_WINDOW_S,
        gt=0,
        le=60,
        description="shortest span between two intervals without current over which the DC "
        "resistance is read, s",
    )
    range_hold_s: float = Field(
        RANGE_HOLD_S,
        gt=0,
        le=86400,
        description="how long samples that asked for a rise beyond min_rise_k..max_rise_k are "
        "held as a model prediction and flagged before the filter tries them again, s",
    )

    def process_noise(self) -> tuple[float, ...]:
        """Process-noise densities per state, in the state order."""
        q = (self.q_current_a2_per_s, self.q_speed_rad2_per_s3, self.q_temperature_k2_per_s,
             self.q_load_torque_nm2_per_s, self.q_inductance_ratio_per_s)  # fmt: skip
        return q[: self.states]

    def initial_variances(self) -> tuple[float, ...]:
        """Initial variances per state, in the state order."""
        p0 = (self.p0_current_a2, self.p0_speed_rad2_per_s2, self.p0_temperature_k2,
              self.p0_load_torque_nm2, self.p0_inductance_ratio)  # fmt: skip
        return p0[: self.states]


#: The data-quality settings (added after the others; see ``DriveEstimator.fingerprint``).
PLAUSIBILITY_FIELDS: tuple[str, ...] = (
    "plausibility_checks", "plausibility_window_s", "implausible_nis", "plausible_nis",
    "stuck_current_step_a", "stuck_fraction", "frozen_current_s", "frozen_voltage_span_v",
    "implausible_dc_current_a", "implausible_persist_s", "plausible_clear_s",
    "plausibility_grace_s", "min_rise_k", "max_rise_k", "range_hold_s", "zero_current_readings",
    "zero_current_a", "emf_voltage_sd_v", "dc_resistance_window_s", "locked_ripple_relative_sd",
)  # fmt: skip

#: The paper's filter restated as densities at 1 ms: 3 states, Q22 = 1e-6 and
#: P22(0) = 4 per sample (combine with ``discretisation="zoh"`` for eqn. 5 itself).
PAPER_TUNING: dict[str, Any] = {
    "states": 3,
    "q_temperature_k2_per_s": 1e-6 / PAPER_SAMPLE_INTERVAL_S,
    "p0_temperature_k2": 4.0,
}
