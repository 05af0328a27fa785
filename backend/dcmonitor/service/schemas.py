"""API schemas (v1): drives, sample batches, estimates, history. Units in every name or doc."""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    ValidationError,
    model_validator,
)

from dcmonitor.estimation.estimator import DriveEstimator
from dcmonitor.estimation.settings import EstimatorSettings
from dcmonitor.physics.parameters import MotorParameters

DriveId = Annotated[
    str, StringConstraints(pattern=r"^[A-Za-z0-9_.-]{1,64}$"), Field(description="drive id")
]


class ThermalLimitsConfig(BaseModel):
    """Alarm thresholds as temperature rise above ambient, K."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    warning_rise_k: float = Field(80.0, gt=0, le=300, description="warning above this rise, K")
    trip_rise_k: float = Field(105.0, gt=0, le=300, description="trip above this rise, K")

    @model_validator(mode="after")
    def _ordered(self) -> ThermalLimitsConfig:
        if self.trip_rise_k <= self.warning_rise_k:
            raise ValueError("trip_rise_k: must be above warning_rise_k")
        return self


class DriveConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    name: str = Field("", max_length=200, description="display name")
    motor: MotorParameters = Field(default_factory=MotorParameters)
    estimator: EstimatorSettings = Field(default_factory=EstimatorSettings)
    ambient_c: float = Field(20.0, ge=-60, le=100, description="ambient temperature, degC")
    limits: ThermalLimitsConfig = Field(default_factory=ThermalLimitsConfig)
    cold_at_creation: bool = Field(
        False,
        description="an admin's word that the motor is at ambient when the drive is created: "
        "its first 300 s of running then calibrate Ra0. Without it (the default) the first "
        "run is not calibrated, for nothing in va and ia tells a warm winding from a higher "
        "Ra0: a winding 15-35 K warm reads 6-14 % more resistance, which a calibration would "
        "turn into a permanent under-reading as large. Declare the motor cold later "
        "(POST /drives/{id}/cold) or let a standstill of 5 H/k0 show it",
    )
    refine_thermal: bool = Field(
        False,
        description="use the thermal parameters k0 and H refined in operation (within 30 % of "
        "the motor's) in the filter and the limits; they are refined and shown either way",
    )

    @model_validator(mode="after")
    def _consistent(self) -> DriveConfig:
        # Each value may be in its range while the set is not (the resistance at this
        # ambient would be negative, say): the estimator is the judge, and says which field.
        DriveEstimator(self.motor, self.estimator, ambient_c=self.ambient_c)
        return self


class DriveCreate(DriveConfig):
    id: DriveId


class DrivePatch(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    name: str | None = Field(None, max_length=200)
    motor: MotorParameters | None = None
    estimator: EstimatorSettings | None = None
    ambient_c: float | None = Field(None, ge=-60, le=100)
    limits: ThermalLimitsConfig | None = None
    refine_thermal: bool | None = None


class Drive(DriveConfig):
    id: str
    created_at: float = Field(description="epoch s")
    updated_at: float = Field(description="epoch s")


class SampleBatch(BaseModel):
    """Samples ``k`` stamped ``t0 + k*dt`` (interval means over the interval ending there)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    seq: int = Field(ge=0, lt=2**63, description="gateway sequence number, increasing per drive")
    t0: float = Field(gt=0, lt=1e11, description="time stamp of the first sample, epoch s")
    dt: float = Field(gt=1e-6, le=1.0, description="sample interval, s")
    va: list[Annotated[float, Field(ge=-1e5, le=1e5)]] = Field(
        min_length=1, description="armature voltage, V (|va| <= 100 kV)"
    )
    ia: list[Annotated[float, Field(ge=-1e5, le=1e5)]] = Field(
        min_length=1, description="armature current, A (|ia| <= 100 kA)"
    )

    @model_validator(mode="after")
    def _same_length(self) -> SampleBatch:
        if len(self.va) != len(self.ia):
            raise ValueError(f"ia: {len(self.ia)} samples, va has {len(self.va)}")
        return self


class DriveBatch(SampleBatch):
    drive_id: DriveId


#: What ``temperature_sd_k`` means, wherever it appears (estimate, live push, history, replay).
TEMPERATURE_SD_DESCRIPTION = (
    "standard deviation of the armature temperature estimate, K: the filter's covariance "
    "combined with the uncertainty of the configured cold resistance Ra0 "
    "— the same for the rise and the absolute temperature"
)


class Limits(BaseModel):
    continuous_current_a: float
    short_time_current_60s_a: float
    short_time_current_600s_a: float
    time_to_limit_s: float | None = Field(description="s at the present current; null: never")
    above_trip_k: float | None = Field(
        None,
        description="how far the rise is above the trip rise, K; null while below it "
        "(the short-time limits then mean nothing: it must cool first)",
    )
    cooling_time_s: float | None = Field(
        None,
        description="above trip only: time to cool back to the trip rise at zero current "
        "and standstill (no fan), s; null while below trip",
    )


#: What ``implausible_fraction`` means, wherever it appears (history, replay).
IMPLAUSIBLE_FRACTION_DESCRIPTION = (
    "fraction of the interval's samples flagged implausible (a frozen, flat-topped, "
    "sign-reversed or lost current channel): the estimate was held as a model prediction, 1"
)


class DataQualityState(BaseModel):
    """Whether the drive's samples are plausible, judged from the filter's innovations."""

    plausible: bool = Field(
        True,
        description="false: no state the model allows explains the samples (a frozen, "
        "flat-topped, sign-reversed or lost current channel); the estimate is held as a model "
        "prediction from the last good one instead of believed",
    )
    reason: str | None = Field(
        None, description="the most specific check that fired, in words; null while plausible"
    )
    checks: list[str] = Field(
        default_factory=list,
        description="every check that fired: frozen, flat_topped, sign_reversed, current_lost, "
        "inconsistent",
    )
    since: float | None = Field(
        None,
        description="epoch s: the time of the last good estimate the prediction is held from; "
        "null while plausible",
    )
    flagged_at: float | None = Field(None, description="epoch s: when the flag was raised")
    held: bool = Field(
        False,
        description="the estimate is held as a prediction for data quality (flagged, or "
        "suspect for less than implausible_persist_s)",
    )


class CoolingState(BaseModel):
    """The cooling-fault detector's verdict (``dcmonitor.estimation.cooling``)."""

    alarm: bool = Field(
        False,
        description="true: the observed temperature runs above what the motor's own recent "
        "thermal model predicts for the measured losses (blocked vents, a dead fan)",
    )
    residual_k: float | None = Field(
        None, description="observed minus predicted rise, K; null while not judged (the "
        "operating point has not held long enough)",
    )  # fmt: skip
    threshold_k: float | None = Field(None, description="the residual that alarms, K")
    since: float | None = Field(None, description="epoch s: when the alarm was raised")


class RefinementState(BaseModel):
    """The thermal parameters refined in operation (``dcmonitor.estimation.thermal_refinement``)
    against the configured (commissioned) ones."""

    k0_w_per_k: float = Field(description="refined heat transfer at rest, W/K")
    h_j_per_k: float = Field(description="refined thermal capacity, J/K")
    k0_drift_pct: float = Field(description="refined k0 against the configured, %")
    h_drift_pct: float = Field(description="refined H against the configured, %")
    evidence_blocks: float = Field(description="60 s blocks of observed running in the fit "
                                   "(older ones count less)")  # fmt: skip
    applied: bool = Field(description="the filter and the limits use the refined values")
    k0_in_use_w_per_k: float | None = Field(
        None, description="heat transfer at rest the filter and the limits use now, W/K (the "
        "configured k0, or once applied the refined one of the last step)")  # fmt: skip
    h_in_use_j_per_k: float | None = Field(
        None, description="thermal capacity the filter and the limits use now, J/K"
    )


class Estimate(BaseModel):
    drive_id: str
    t: float = Field(description="time of the estimate, epoch s")
    speed_rad_s: float
    speed_rpm: float
    temperature_c: float = Field(description="armature temperature, degC")
    temperature_rise_k: float = Field(description="above ambient, K")
    temperature_sd_k: float = Field(
        ge=0,
        description=TEMPERATURE_SD_DESCRIPTION,
    )
    current_a: float = Field(description="filtered armature current, A")
    current_rms_a: float = Field(description="RMS current over the last ~1 s, A")
    current_mean_a: float | None = Field(
        None,
        description="mean armature current over the last ~1 s of samples, A (null until "
        "a batch after a restart)",
    )
    observable: bool = Field(
        description="false: the temperature is a model prediction only (no current, or the "
        "samples are held as implausible)"
    )
    limits: Limits
    alarm: str = Field(description="ok | warning | trip")
    start: str = Field(
        "new",
        description="how the thermal state began: new (a new drive, at ambient), "
        "checkpoint (restored after a restart), hot (no usable checkpoint: started at the "
        "hot-start rise)",
    )
    resumed: bool = Field(
        False, description="restored or hot-started and no current since: a model prediction"
    )
    data_quality: DataQualityState = Field(
        default_factory=DataQualityState,
        description="whether the samples are plausible; while not, the estimate is a prediction",
    )
    cooling: CoolingState = Field(
        default_factory=CoolingState, description="the cooling-fault detector's verdict"
    )
    refinement: RefinementState | None = Field(
        None, description="the thermal parameters refined in operation, and their drift"
    )


class IngestAck(BaseModel):
    drive_id: str
    seq: int
    accepted: bool = Field(description="false for a duplicate seq (already applied)")
    duplicate: bool
    estimate: Estimate | None
    stream_seq: int | None = Field(
        None,
        description="scale-out only: the batch's sequence number in the stream, where it is "
        "durable (applied by a worker soon after; the estimate is then null); null when the "
        "service applied and committed the batch before answering",
    )


def field_errors(e: ValidationError, prefix: tuple[str, ...] = ()) -> list[dict[str, Any]]:
    """Where (``loc``, after ``prefix``), what and which kind: never the input itself, which
    may be huge or not JSON (NaN)."""
    return [{"loc": [*prefix, *x["loc"]], "msg": x["msg"], "type": x["type"]} for x in e.errors()]


def finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


class ValidationIssue(BaseModel):
    loc: list[str | int] = Field(description="where: body/query/path, then the field")
    msg: str
    type: str


class ErrorResponse(BaseModel):
    """Every 4xx and 5xx answer: a message, or for a 422 the fields and what is wrong."""

    detail: str | list[ValidationIssue]


#: The error answers any route may give (documented once, for the whole API).
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    status: {"model": ErrorResponse, "description": text}
    for status, text in (
        (401, "no token, or an unknown or revoked one"),
        (403, "the token's role or drives do not allow this"),
        (404, "no such drive or alarm"),
        (409, "conflict: the drive exists, or the batch goes back in time"),
        (413, "request body too large"),
        (415, "not application/json"),
        (422, "invalid input: the detail names the field"),
        (429, "rate limit exceeded; see Retry-After"),
        (503, "storage unavailable"),
    )
}
